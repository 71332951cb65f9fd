"""Runtime: history sampled at the model's control period whatever the scan rate; clear errors for bad files."""

import json
import math
import shutil
import zipfile

import numpy as np
import pytest
import torch
from test_export import SMALL, il_td3_networks, observations, reference_decisions

from iltd3_nav.export import export_policy, export_random_policy
from iltd3_nav.runtime import ModelError, NavigationPolicy


@pytest.fixture(scope="module")
def networks():
    return il_td3_networks(seed=5)


@pytest.fixture
def policy(networks, tmp_path):
    actors, critic = networks
    return NavigationPolicy.load(export_policy(tmp_path / "p.pt", algorithm="il-td3", actors=actors,
                                               critic=critic, network=SMALL))


def test_40hz_scans_feed_the_history_at_the_control_period(policy, networks):
    obs = observations(40, seed=2)  # 1 s at 40 Hz
    got = np.stack([policy.decide(o, 0.025 * i) for i, o in enumerate(obs)])
    boundary = obs[::4]  # the scans that open each 0.1 s step are the history entries
    expected = reference_decisions(*networks, boundary, SMALL.history)
    np.testing.assert_allclose(got[::4], expected, atol=1e-6)
    # Between boundaries the freshest scan stands in for the open step's entry.
    for i in (5, 6, 7, 22):
        window = np.concatenate([boundary[: i // 4], obs[i:i + 1]])
        np.testing.assert_allclose(got[i], reference_decisions(*networks, window, SMALL.history)[-1], atol=1e-6)


def test_5hz_scans_are_held_over_the_skipped_step(policy, networks):
    obs = observations(8, seed=3)
    got = np.stack([policy.decide(o, 0.2 * i) for i, o in enumerate(obs)])
    held = np.repeat(obs, 2, axis=0)  # what a 10 Hz sample-and-hold of the 5 Hz lidar sees
    np.testing.assert_allclose(got, reference_decisions(*networks, held, SMALL.history)[::2], atol=1e-6)


def test_jittered_stamps_still_step_once_per_period(policy, networks):
    obs = observations(10, seed=4)
    stamps = 0.1 * np.arange(10) + np.random.default_rng(0).uniform(-0.008, 0.008, 10)
    got = np.stack([policy.decide(o, s) for o, s in zip(obs, stamps, strict=True)])
    np.testing.assert_allclose(got, reference_decisions(*networks, obs, SMALL.history), atol=1e-6)


def test_reset_and_a_backward_clock_jump_restart_the_history(policy, networks):
    obs = observations(6, seed=6)
    first = [policy.decide(o, 0.1 * i) for i, o in enumerate(obs)]
    policy.reset()
    np.testing.assert_allclose([policy.decide(o, 5 + 0.1 * i) for i, o in enumerate(obs)], first, atol=1e-6)
    np.testing.assert_allclose([policy.decide(o, 0.1 * i) for i, o in enumerate(obs)], first, atol=1e-6)


def test_act_maps_a_raw_scan_to_si_commands_within_limits(tmp_path):
    policy = NavigationPolicy.load(export_random_policy(tmp_path / "p.pt"))
    ranges = np.full(1800, np.inf)
    ranges[:100] = 0.0  # dropouts, as some drivers report them
    for t in range(5):
        v, w = policy.act(ranges, -math.pi, 2 * math.pi / 1800, 0.1, 12.0, pose=(0.0, 0.0, 0.3),
                          goal=(2.0, 1.0), stamp=0.1 * t)
        assert 0.0 <= v <= 0.5 and -1.0 <= w <= 1.0


def rewrite_metadata(src, dst, **changes):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename.endswith("extra/metadata.json"):
                data = json.dumps({**json.loads(data), **changes}).encode()
            zout.writestr(item, data)


def test_bad_model_files_raise_model_error_naming_the_file(tmp_path):
    good = export_random_policy(tmp_path / "good.pt")
    cases = {"missing.pt": None, "garbage.pt": b"not a model at all"}
    for name, content in cases.items():
        if content is not None:
            (tmp_path / name).write_bytes(content)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    other_zip = tmp_path / "other.pt"
    with zipfile.ZipFile(other_zip, "w") as archive:
        archive.writestr("hello.txt", "hi")
    future = tmp_path / "future.pt"
    rewrite_metadata(good, future, format_version=99)
    plain = tmp_path / "plain.pt"
    torch.jit.save(torch.jit.script(torch.nn.Linear(2, 2)), str(plain))
    expectations = {"missing.pt": "no such model file", "garbage.pt": "not an exported model",
                    truncated.name: "not an exported model|corrupt", other_zip.name: "corrupt",
                    future.name: "format version 99", plain.name: "no metadata.json"}
    for name, message in expectations.items():
        with pytest.raises(ModelError, match=message) as error:
            NavigationPolicy.load(tmp_path / name)
        assert str(tmp_path / name) in str(error.value)
        assert isinstance(error.value, ValueError)


def test_a_copied_model_still_loads(tmp_path):
    good = export_random_policy(tmp_path / "good.pt")
    shutil.copy(good, tmp_path / "copy.pt")
    assert NavigationPolicy.load(tmp_path / "copy.pt").metadata["algorithm"] == "il-td3"
