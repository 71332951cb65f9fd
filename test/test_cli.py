"""The `iltd3` entry point: every subcommand explains itself, and the help shows only defaults that mean something."""

from __future__ import annotations

import argparse

import pytest

from iltd3_nav.cli import SUBCOMMANDS, HelpFormatter, main


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_every_subcommand_help_shows_meaningful_defaults_only(name, capsys):
    with pytest.raises(SystemExit) as stop:
        main([name, "--help"])
    assert stop.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith(f"usage: iltd3 {name}")
    for noise in ("(default: None)", "(default: )", "``"):
        assert noise not in text, f"iltd3 {name} --help shows {noise!r}"
    flag = ""
    for line in text.splitlines():  # True / False only on --x/--no-x pairs, never on a one-way --no-x switch
        flag = line.split()[0] if line.startswith("  -") else flag
        if "(default: True)" in line or "(default: False)" in line:
            assert ", --no-" in flag or flag.endswith(","), f"iltd3 {name} --help: {flag} shows a switch's default"


def test_help_formatter_rules():
    description = "Prose ``x`` wrapped, --a-long-flag-name kept whole. " * 3 + "\n\n  example --a 1"
    parser = argparse.ArgumentParser(formatter_class=HelpFormatter, description=description)
    parser.add_argument("--rate", type=float, default=10.0, help="Hz")
    parser.add_argument("--out", required=True, help="folder")
    parser.add_argument("--no-bar", dest="bar", action="store_false", help="no progress bar")
    parser.add_argument("--beams", type=int, nargs="+", default=[360, 1800], help="beam counts")
    parser.add_argument("--width", type=float, default=0.2, help="m (default 0.2, the robot's)")
    parser.add_argument("--bags", nargs="*", default=[], help="recorded bags")
    parser.add_argument("--lockstep", action=argparse.BooleanOptionalAction, default=True, help="wait for replies")
    text = parser.format_help()
    assert "recorded bags\n" in text and "wait for replies (default: True)" in text
    assert "Hz (default: 10.0)" in text and "beam counts (default: 360 1800)" in text
    assert "folder\n" in text and "no progress bar\n" in text and "(default 0.2, the robot's)\n" in text
    assert "Prose `x` wrapped," in text and "\n  example --a 1\n" in text  # examples keep their layout
    assert text.count("--a-long-flag-name") == 3  # never split at its hyphens


def test_version_and_unknown_command(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("iltd3_nav ")
    assert main(["fly"]) == 2
    assert "unknown command 'fly'\n" in capsys.readouterr().err
    assert main(["evalute"]) == 2
    assert "unknown command 'evalute' (did you mean 'evaluate'?)" in capsys.readouterr().err
    assert main([]) == 2
    assert capsys.readouterr().err.startswith("usage: iltd3 COMMAND")
