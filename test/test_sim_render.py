"""`iltd3 render`: world pictures and driven episodes as PNG and GIF."""

import yaml

from iltd3_nav.sim import render

ROOM = {"name": "room", "bounds": [0, 0, 5, 5], "time_limit": 20.0, "circles": [[2.5, 2.5, 0.4]],
        "moving": [{"radius": 0.2, "speed": 0.3, "waypoints": [[1, 4], [4, 4]]}],
        "runs": [{"start": [1, 1, 0], "goal": [4, 2]}]}


def test_world_png(tmp_path, capsys):
    out = tmp_path / "world.png"
    assert render.main(["--world", "test", "-o", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_episode_png_and_gif(tmp_path, capsys):
    world = tmp_path / "room.yaml"
    world.write_text(yaml.safe_dump(ROOM))
    png, gif = tmp_path / "ep.png", tmp_path / "ep.gif"
    assert render.main(["--world", str(world), "--controller", "expert", "--beams", "90", "-o", str(png),
                        "--gif", str(gif)]) == 0
    assert png.stat().st_size > 1000 and gif.read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    assert "run 0: reached" in capsys.readouterr().out


def test_bad_runs_are_reported(capsys):
    assert render.main(["--world", "test", "--controller", "dwa", "--runs", "70"]) == 2
    assert "run indices" in capsys.readouterr().err
