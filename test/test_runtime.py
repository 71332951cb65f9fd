"""Runtime: history sampled at the model's control period whatever the scan rate; clear errors for bad files."""

import io
import json
import math
import shutil
import struct
import zipfile

import numpy as np
import pytest
import torch
from test_export import SMALL, SMALL_FF, il_td3_networks, observations, reference_decisions, without_numpy_step

from iltd3_nav.export import export_policy, export_random_policy
from iltd3_nav.models import Actor, Critic, NetworkConfig
from iltd3_nav.perception import ObservationSpec, abstract_scan, goal_features, normalize_observation
from iltd3_nav.runtime import ModelError, NavigationPolicy, NumpyStep, TorchScriptStep, fuse, is_exported_model
from iltd3_nav.sim.robot import ActionLimits

ENGINE_ATOL = 1e-5
"""How close the numpy decision step must stay to the TorchScript module (float32 sums in another order)."""


@pytest.fixture(autouse=True)
def one_torch_thread():
    """As the navigator runs: on this shared 2-core machine a second intra-op thread makes the long
    TorchScript reference streams below several times slower."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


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


@pytest.fixture
def lstm_policy(tmp_path):
    """A TD3-LSTM file: its one action always reads the whole window (IL-TD3's may come from its feed-forward
    actor, which would hide a wrong history)."""
    torch.manual_seed(11)
    actor = Actor(SMALL)
    path = export_policy(tmp_path / "lstm.pt", algorithm="td3-lstm", actors=[actor], critic=None, network=SMALL)
    return NavigationPolicy.load(path), lambda window: reference_decisions([actor], None, window, SMALL.history)[-1]


def test_a_slightly_earlier_stamp_stays_in_the_open_step(lstm_policy):
    """Up to one period backwards (reordered scans, a clock corrected by a few ms) neither restarts the history
    nor becomes a history entry: the scan stands in for the open step's freshest one."""
    policy, expected = lstm_policy
    obs = observations(5, seed=9)
    for i in range(3):
        policy.decide(obs[i], 0.1 * i)  # steps 0, 1, 2 opened by obs 0, 1, 2
    np.testing.assert_allclose(policy.decide(obs[3], 0.15), expected(obs[[0, 1, 3]]), atol=1e-6)
    # step 2 closes with its opening scan, not the late one
    np.testing.assert_allclose(policy.decide(obs[4], 0.3), expected(obs[[0, 1, 2, 4]]), atol=1e-6)


def test_a_gap_longer_than_the_history_re_anchors_the_step_grid(lstm_policy):
    """After more than H missed periods the held scan fills the history and the next step opens at the new scan's
    stamp, so its period boundaries follow the new scans rather than the old grid."""
    policy, expected = lstm_policy
    obs = observations(5, seed=10)
    policy.decide(obs[0], 0.0)
    policy.decide(obs[1], 0.1)
    policy.decide(obs[2], 1.05)  # 9 boundaries later: steps 2-9 hold obs 1, step 10 opens at 1.05
    held = obs[[0, 1, *[1] * 8]]
    # inside step 10 (1.05-1.15); the old grid would have opened step 11 at 1.1 with obs 2 closing step 10
    np.testing.assert_allclose(policy.decide(obs[3], 1.12), expected(np.concatenate([held, obs[3:4]])), atol=1e-6)
    np.testing.assert_allclose(policy.decide(obs[4], 1.16), expected(np.concatenate([held, obs[[2, 4]]])), atol=1e-6)


def test_a_stamp_more_than_a_period_back_restarts_the_history(lstm_policy):
    """1.5 periods before the open step is a clock jump, not a reordered scan: the history starts again."""
    policy, expected = lstm_policy
    obs = observations(4, seed=14)
    for i in range(3):
        policy.decide(obs[i], 0.1 * i)  # step 2 opened at 0.2
    np.testing.assert_allclose(policy.decide(obs[3], 0.05), expected(obs[3:4]), atol=1e-6)


def test_a_skipped_boundary_keeps_the_step_grid(lstm_policy):
    """A scan two periods after the last opens the step after the skipped one, and the grid stays t0 + kT: the
    next scan one period later opens exactly one more step."""
    policy, expected = lstm_policy
    obs = observations(4, seed=15)
    policy.decide(obs[0], 0.0)
    np.testing.assert_allclose(policy.decide(obs[1], 0.2), expected(obs[[0, 0, 1]]), atol=1e-6)
    np.testing.assert_allclose(policy.decide(obs[2], 0.3), expected(obs[[0, 0, 1, 2]]), atol=1e-6)
    np.testing.assert_allclose(policy.decide(obs[3], 0.35), expected(obs[[0, 0, 1, 3]]), atol=1e-6)


def test_a_non_finite_stamp_is_refused_and_leaves_the_history_as_it_was(lstm_policy):
    """A NaN stamp would become the step grid's origin and break every later call with an unrelated error."""
    policy, expected = lstm_policy
    obs = observations(2, seed=20)
    policy.decide(obs[0], 0.0)
    for stamp in (math.nan, math.inf):
        with pytest.raises(ValueError, match="stamp must be a finite time"):
            policy.decide(obs[1], stamp)
    np.testing.assert_allclose(policy.decide(obs[1], 0.1), expected(obs[[0, 1]]), atol=1e-6)


def test_decide_keeps_its_own_copy_of_the_observation(lstm_policy):
    """A caller that refills one buffer for every scan must not rewrite the scan held over skipped boundaries, nor
    the last observation already handed out."""
    policy, expected = lstm_policy
    obs = observations(3, seed=16)
    buffer = obs[0].copy()
    policy.decide(buffer, 0.0)
    buffer[:] = obs[1]
    policy.decide(buffer, 0.1)
    seen = policy.last_observation
    buffer[:] = obs[2]
    np.testing.assert_array_equal(seen, obs[1])
    np.testing.assert_allclose(policy.decide(buffer, 0.3), expected(obs[[0, 1, 1, 2]]), atol=1e-6)


def test_reset_forgets_the_last_observation_and_q_values(policy):
    obs = observations(2, seed=17)
    policy.decide(obs[0], 0.0)
    policy.decide(obs[1], 0.1)
    np.testing.assert_array_equal(policy.last_observation, obs[1])
    assert policy.last_q.shape == (2,)
    policy.reset()
    assert policy.last_observation is None and policy.last_q.size == 0


def test_a_clock_jump_back_restarts_the_recovery_rule_too(tmp_path):
    """A reset sim clock or a replayed bag: the rule's timers are stamps on the old clock, so a rule that kept them
    would go on turning (or never turn) for as long as the old clock was ahead."""
    from iltd3_nav.recovery import RecoveryConfig

    path = export_random_policy(tmp_path / "r.pt", recovery=RecoveryConfig())
    jumped, fresh = NavigationPolicy.load(path), NavigationPolicy.load(path)
    for policy in (jumped, fresh):
        policy._decision = StandingStep(policy._decision)
    obs = observations(1, seed=18)[0]
    for k in range(40):  # 1 s at 40 Hz from t = 100 s: turning from 100.9 s until 102.4 s
        jumped.decide(obs, 100.0 + 0.025 * k)
    assert jumped.recovering, "the test needs the rule to act before the jump"
    after = [(jumped.decide(obs, 0.025 * k).tolist(), jumped.recovering) for k in range(60)]
    expected = [(fresh.decide(obs, 0.025 * k).tolist(), fresh.recovering) for k in range(60)]
    assert after == expected
    assert [k for k, (_, recovering) in enumerate(after) if recovering] == list(range(36, 60))


def test_copies_share_the_model_but_not_the_history_or_the_rule(tmp_path):
    from iltd3_nav.recovery import RecoveryConfig

    # every proposal counts as standing, so each robot's rule turns 0.9 s after that robot's first scan
    path = export_random_policy(tmp_path / "r.pt", recovery=RecoveryConfig(stand_speed=1.0, recovery_time=0.5))
    streams = observations(30, seed=7), observations(26, seed=8)
    alone = []
    for obs in streams:  # each stream through its own freshly loaded policy
        fresh = NavigationPolicy.load(path)
        alone.append([(fresh.decide(o, 0.1 * i), fresh.recovering) for i, o in enumerate(obs)])
    assert any(r for _, r in alone[0]), "the test needs the rule to act"
    first = NavigationPolicy.load(path)
    first.decide(streams[1][0], 0.0)  # a history of its own before the copy: the copy starts empty
    pair = first.copy(), first
    assert pair[0]._decision is first._decision, "a copy shares the loaded step rather than loading again"
    pair[1].reset()
    together = [[], []]
    for i in range(30):  # interleaved; the second robot starts 0.4 s later (a shared rule would run on one clock)
        together[0].append((pair[0].decide(streams[0][i], 0.1 * i), pair[0].recovering))
        if i >= 4:
            together[1].append((pair[1].decide(streams[1][i - 4], 0.1 * i), pair[1].recovering))
    for got, expected in zip(together, alone, strict=True):
        np.testing.assert_array_equal([a for a, _ in got], [a for a, _ in expected])
        assert [r for _, r in got] == [r for _, r in expected]


def test_act_maps_a_raw_scan_to_si_commands_within_limits(tmp_path):
    policy = NavigationPolicy.load(export_random_policy(tmp_path / "p.pt"))
    ranges = np.full(1800, np.inf)
    ranges[:100] = 0.0  # dropouts, as some drivers report them
    for t in range(5):
        v, w = policy.act(ranges, -math.pi, 2 * math.pi / 1800, 0.1, 12.0, pose=(0.0, 0.0, 0.3),
                          goal=(2.0, 1.0), stamp=0.1 * t)
        assert 0.0 <= v <= 0.5 and -1.0 <= w <= 1.0


def test_act_observes_with_the_models_max_range_and_the_lidar_mounting(tmp_path, monkeypatch):
    """The observation act() hands the decision is perception's for the model's P_max (5 m) and the mounting it
    is given. A 3.5 m lidar (TurtleBot's LDS) reports open directions as inf: they must read as the model's free
    5 m, not as walls at the lidar's 3.5 m; the mounting moves the sectors."""
    policy = NavigationPolicy.load(export_random_policy(tmp_path / "p.pt"))
    seen = []
    decide = policy.decide
    monkeypatch.setattr(policy, "decide", lambda obs, stamp, held=False: seen.append(obs) or decide(obs, stamp, held))
    ranges = np.full(360, np.inf, np.float32)
    ranges[170:190] = 1.0  # a wall ahead
    scan = (ranges, -math.pi, 2 * math.pi / 360, 0.12, 3.5)
    policy.act(*scan, pose=(0.0, 0.0, 0.0), goal=(2.0, 1.0), stamp=0.0, yaw_offset=0.4, lidar_x_offset=0.2)
    sectors = abstract_scan(*scan, max_range=5.0, yaw_offset=0.4, lidar_x_offset=0.2)
    np.testing.assert_array_equal(seen[0], normalize_observation(sectors, *goal_features(0.0, 0.0, 0.0, 2.0, 1.0),
                                                                 policy.spec))
    assert policy.spec.max_range == 5.0 and seen[0][:36].max() == 1.0  # the open side reads 5 m
    assert not np.array_equal(sectors, abstract_scan(*scan, max_range=5.0))  # the mounting mattered


def test_act_observes_the_goal_from_the_pose_with_the_chosen_range_encodings(tmp_path, monkeypatch):
    """act() passes the whole pose (position and heading) and the driver's range encodings on to perception."""
    policy = NavigationPolicy.load(export_random_policy(tmp_path / "p.pt"))
    seen = []
    decide = policy.decide
    monkeypatch.setattr(policy, "decide", lambda obs, stamp, held=False: seen.append(obs) or decide(obs, stamp, held))
    ranges = np.full(360, 2.0, np.float32)
    ranges[:90] = 0.0  # a driver that writes 0.0 for "no return"
    ranges[90:180] = 20.0  # and garbage beyond range_max
    scan = (ranges, -math.pi, 2 * math.pi / 360, 0.1, 10.0)
    pose, goal = (1.0, -2.0, 0.7), (3.0, 1.0)
    policy.act(*scan, pose=pose, goal=goal, stamp=0.0, zero_means="no_return", above_max_means="invalid")
    sectors = abstract_scan(*scan, max_range=5.0, zero_means="no_return", above_max_means="invalid")
    np.testing.assert_array_equal(seen[0], normalize_observation(sectors, *goal_features(*pose, *goal), policy.spec))
    assert not np.array_equal(sectors, abstract_scan(*scan, max_range=5.0)), "the encodings mattered"
    assert goal_features(*pose, *goal) != goal_features(0.0, 0.0, 0.0, *goal), "the pose mattered"


def test_the_recovery_rule_uses_the_models_observation_limits_and_scan(tmp_path):
    """A model with 24 sectors and a 1 m/s, 2 rad/s robot: the rule reads the model's sectors (not 36), judges
    standing in the model's speeds, and turns to the open side of the scan it is given (here the right)."""
    from iltd3_nav.recovery import RecoveryConfig

    spec, limits = ObservationSpec(sectors=24, max_range=3.5), ActionLimits(v_min=0.0, v_max=1.0, w_max=2.0)
    network = NetworkConfig(obs_dim=spec.size, hidden=(16,))
    torch.manual_seed(3)
    path = export_policy(tmp_path / "r.pt", algorithm="td3", actors=[Actor(network)], critic=None, network=network,
                         observation=spec, action_limits=limits, recovery=RecoveryConfig())
    ranges = np.where(np.arange(360) < 180, 4.0, 0.4)  # open on the right (bearings -pi..0), near on the left
    scan = (ranges, -math.pi, 2 * math.pi / 360, 0.1, 10.0)
    standing = NavigationPolicy.load(path)
    standing._decision = StandingStep(standing._decision)  # v = v_min = 0
    commands = [standing.act(*scan, pose=(0, 0, 0), goal=(3, 0), stamp=0.025 * k) for k in range(40)]
    assert [k for k, (_, w) in enumerate(commands) if w == pytest.approx(-2.0)] == [36, 37, 38, 39]
    assert commands[35][1] == pytest.approx(0.3 * 2.0)
    creeping = NavigationPolicy.load(path)
    creeping._decision = StandingStep(creeping._decision, proposal=(-0.85, 0.0))  # 0.075 m/s: faster than 0.05
    for k in range(80):
        v, _ = creeping.act(*scan, pose=(0, 0, 0), goal=(3, 0), stamp=0.025 * k)
        assert v == pytest.approx(0.075) and not creeping.recovering


def rewrite_metadata(src, dst, drop=(), **changes):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename.endswith("extra/metadata.json"):
                metadata = {**json.loads(data), **changes}
                data = json.dumps({k: v for k, v in metadata.items() if k not in drop}).encode()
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
    checkpoint = tmp_path / "checkpoint.pt"  # what `iltd3 train` writes, before `iltd3 export`
    torch.save({"format": "iltd3-checkpoint", "actor": torch.nn.Linear(2, 2).state_dict()}, checkpoint)
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "checkpoint.pt").write_bytes(checkpoint.read_bytes())
    flipped = tmp_path / "flipped.pt"  # one bit of one weight: torch alone loads it, and it drives differently
    with zipfile.ZipFile(good) as archive:
        weights = next(i for i in archive.infolist() if "/data/" in i.filename and i.file_size >= 4)
    raw = bytearray(good.read_bytes())
    name_length, extra_length = struct.unpack_from("<HH", raw, weights.header_offset + 26)  # the local header's
    raw[weights.header_offset + 30 + name_length + extra_length + 3] ^= 0x01  # (torch pads data in its extra)
    flipped.write_bytes(bytes(raw))
    method = tmp_path / "method.pt"  # one bit of the first member's compression method in the central directory:
    raw = bytearray(good.read_bytes())  # 0 (stored) -> 64, which zipfile does not implement (NotImplementedError)
    raw[raw.find(b"PK\x01\x02") + 10] ^= 0x40
    method.write_bytes(bytes(raw))
    bad_period, bad_history = tmp_path / "period.pt", tmp_path / "history.pt"
    rewrite_metadata(good, bad_period, control_period=-0.1)
    rewrite_metadata(good, bad_history, history=7)
    expectations = {"missing.pt": "no such model file", "garbage.pt": "not an exported model",
                    flipped.name: "checksum mismatch in", method.name: "corrupt",
                    bad_period.name: "control_period -0.1 is not a positive",
                    bad_history.name: "history 7 in the metadata does not match the network's H = 4",
                    truncated.name: "not an exported model|corrupt", other_zip.name: "no metadata.json",
                    future.name: "format version 99", plain.name: "no metadata.json",
                    checkpoint.name: "a torch.save file .a training checkpoint.*iltd3 export",
                    "run": "is a folder, not a model file .a training run: export it first"}
    for name, message in expectations.items():
        with pytest.raises(ModelError, match=message) as error:
            NavigationPolicy.load(tmp_path / name)
        assert str(tmp_path / name) in str(error.value)
        assert isinstance(error.value, ValueError)


def replace_member(src, dst, name, data: bytes):
    """A copy of an exported model with the extra file ``name`` replaced by ``data``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            zout.writestr(item, data if item.filename.endswith(f"extra/{name}") else zin.read(item))
    return dst


def test_unusable_metadata_raises_model_error_naming_the_file_and_the_problem(tmp_path):
    good = export_random_policy(tmp_path / "good.pt")
    observation = ObservationSpec(sectors=35).to_dict()
    cases = {
        "version1.pt": (dict(format_version=1), "model format version 1 is not supported"),
        "no-history.pt": (dict(drop=("history",)), "metadata lacks 'history'"),
        "zero-period.pt": (dict(control_period=0.0), "control_period 0.0 is not a positive number"),
        "endless-period.pt": (dict(control_period=math.inf), "control_period inf is not a positive number"),
        "half-history.pt": (dict(history=4.5), "history 4.5 in the metadata does not match the network's H = 4"),
        "sectors.pt": (dict(observation=observation), "built for 38 inputs, the observation it describes has 37"),
        "sectors-only.pt": (dict(observation=observation, drop=("network",)), "does not run with its metadata"),
    }
    for name, (changes, _) in cases.items():
        rewrite_metadata(good, tmp_path / name, **changes)
    raw = {"not-json.pt": ("metadata.json", b"{format_version: 3", "metadata.json is not valid JSON"),
           "list.pt": ("metadata.json", b"[2, 3]", "model format version None is not supported"),
           "npz.pt": ("numpy_step.npz", b"not an npz", "its numpy_step.npz is unreadable")}
    for name, (member, data, _) in raw.items():
        replace_member(good, tmp_path / name, member, data)
    expectations = {name: message for name, (_, message) in cases.items()} | {n: m for n, (_, _, m) in raw.items()}
    for name, message in expectations.items():
        with pytest.raises(ModelError, match=message) as error:
            NavigationPolicy.load(tmp_path / name)
        assert str(tmp_path / name) in str(error.value)


def test_a_numpy_step_of_an_unknown_layout_is_fused_again_from_the_module(tmp_path):
    """A file from a newer exporter whose stored arrays this runtime cannot read runs on the step fused from its
    module (needs torch), never on arrays it would misread."""
    good = export_random_policy(tmp_path / "good.pt", seed=2)
    with zipfile.ZipFile(good) as archive:
        member = next(n for n in archive.namelist() if n.endswith("extra/numpy_step.npz"))
        with np.load(io.BytesIO(archive.read(member))) as stored:
            arrays = {name: stored[name] for name in stored.files}
    arrays["layout"] = np.array(json.dumps({**json.loads(str(arrays["layout"])), "version": 99}))
    arrays["obs_weight"] = np.zeros_like(arrays["obs_weight"])  # what a misreading would run on
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    newer = replace_member(good, tmp_path / "newer.pt", "numpy_step.npz", buffer.getvalue())
    ours, reference = NavigationPolicy.load(newer), NavigationPolicy.load(good)
    for t, obs in enumerate(observations(20, seed=19)):
        np.testing.assert_array_equal(ours.decide(obs, 0.1 * t), reference.decide(obs, 0.1 * t))


def test_an_unknown_engine_is_refused(tmp_path):
    with pytest.raises(ValueError, match="unknown engine 'onnx'"):
        NavigationPolicy.load(export_random_policy(tmp_path / "p.pt"), engine="onnx")


def test_only_files_iltd3_export_wrote_count_as_exported_models(tmp_path):
    good = export_random_policy(tmp_path / "good.pt")
    plain = tmp_path / "plain.pt"  # TorchScript without the metadata
    torch.jit.save(torch.jit.script(torch.nn.Linear(2, 2)), str(plain))
    checkpoint = tmp_path / "checkpoint.pt"
    torch.save({"actor": torch.nn.Linear(2, 2).state_dict()}, checkpoint)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a model")
    assert is_exported_model(good)
    for other in (plain, checkpoint, garbage, tmp_path / "missing.pt", tmp_path):
        assert not is_exported_model(other), other


def test_the_load_time_check_refuses_a_numpy_step_that_does_not_reproduce_the_module(tmp_path):
    """What stands between a file exported before the numpy step (fused at load) and a robot driving on a
    misfused step: a wrong recurrent weight only shows from the second step on, a wrong action layer of a model
    without a critic only in the action."""
    module = torch.jit.load(str(export_random_policy(tmp_path / "p.pt", algorithm="td3-lstm", seed=4)))
    arrays, layout = fuse(module)
    reference = TorchScriptStep(module)
    NumpyStep(arrays, layout).check(reference)  # the true fusion passes
    last = max((k for k in arrays if k.startswith("group0.") and k.endswith(".bias")),
               key=lambda k: int(k.split(".")[1]))
    for name in ("w_hh", last):
        wrong = {**arrays, name: arrays[name] + np.float32(0.1)}
        with pytest.raises(ValueError, match="does not reproduce this model's TorchScript module"):
            NumpyStep(wrong, layout).check(reference)


def test_a_copied_model_still_loads(tmp_path):
    good = export_random_policy(tmp_path / "good.pt")
    shutil.copy(good, tmp_path / "copy.pt")
    assert NavigationPolicy.load(tmp_path / "copy.pt").metadata["algorithm"] == "il-td3"


def assert_same_decision(action: np.ndarray, q: np.ndarray, expected_action: np.ndarray,
                         expected_q: np.ndarray) -> None:
    """Same Q and action; where the reference's best two Q are closer than float32 rounding can resolve,
    either proposal is a correct answer, so the action is compared only where Q decides clearly."""
    np.testing.assert_allclose(q, expected_q, rtol=0, atol=ENGINE_ATOL)
    best = np.sort(expected_q)
    if len(best) < 2 or best[-1] - best[-2] > 10 * ENGINE_ATOL:
        np.testing.assert_allclose(action, expected_action, rtol=0, atol=ENGINE_ATOL)


def assert_numpy_step_matches(path, steps: int = 2000) -> set[int]:
    """Feed both steps the same long random stream, each its own state; returns the proposals executed."""
    module = torch.jit.load(str(path))
    ours, reference = NumpyStep.from_module(module), TorchScriptStep(module)
    state, reference_state = ours.initial_state(), reference.initial_state()
    chosen = set()
    for step, obs in enumerate(observations(steps, seed=11)):
        (action, state, q), (expected_action, reference_state, expected_q) = (
            ours(obs, state, step), reference(obs, reference_state, step))
        np.testing.assert_allclose(state, reference_state, rtol=0, atol=ENGINE_ATOL)
        assert_same_decision(action, q, expected_action, expected_q)
        if len(expected_q):
            chosen.add(int(np.argmax(expected_q)))
    return chosen


@pytest.mark.parametrize("algorithm", ["td3", "td3-lstm", "il-td3"])
def test_numpy_step_matches_the_torchscript_module(tmp_path, algorithm):
    chosen = assert_numpy_step_matches(export_random_policy(tmp_path / "p.pt", algorithm=algorithm, seed=7))
    assert chosen == ({0, 1} if algorithm == "il-td3" else set())


def test_numpy_step_matches_any_mix_of_proposers(tmp_path):
    """Recurrent and feed-forward actors of several depths in any order, a feed-forward critic, and actors
    without a critic (only the first one acts): whatever ``StreamingPolicy`` the exporter can write."""
    torch.manual_seed(2)
    shallow = NetworkConfig(hidden=(24,))
    actors = [Actor(SMALL_FF), Actor(SMALL), Actor(shallow), Actor(SMALL)]
    mixed = export_policy(tmp_path / "mixed.pt", algorithm="il-td3", actors=actors, critic=Critic(SMALL_FF),
                          network=SMALL)
    assert assert_numpy_step_matches(mixed, steps=1000) == {0, 1, 2, 3}
    obs = observations(20, seed=12)
    for k, actor in enumerate(actors):  # a fixed proposal (iltd3 evaluate --proposal) is that actor's action
        fixed = NavigationPolicy.load(mixed, proposal=k)
        np.testing.assert_allclose(np.stack([fixed.decide(o, 0.1 * t) for t, o in enumerate(obs)]),
                                   reference_decisions([actor], None, obs, SMALL.history), atol=1e-5)
    recurrent_il = export_policy(tmp_path / "recurrent-il.pt", algorithm="il-td3", actors=actors[1::2][::-1],
                                 critic=Critic(SMALL), network=SMALL)
    assert assert_numpy_step_matches(recurrent_il, steps=1000) == {0, 1}
    for name, proposers in (("ff-first.pt", actors[:2]), ("recurrent-first.pt", actors[1:3])):
        assert_numpy_step_matches(export_policy(tmp_path / name, algorithm="il", actors=proposers, critic=None,
                                                network=SMALL), steps=200)


NO_TORCH = """
import importlib.abc, json, sys
class NoTorch(importlib.abc.MetaPathFinder):  # as on a robot where torch is not installed
    def find_spec(self, name, path, target=None):
        if name == "torch" or name.startswith("torch."):
            raise ModuleNotFoundError(f"No module named {name!r}")
sys.meta_path.insert(0, NoTorch())
import numpy as np
from iltd3_nav.runtime import ModelError, NavigationPolicy
observations = np.load(sys.argv[2])
try:
    policy = NavigationPolicy.load(sys.argv[1])
except ModelError as error:
    print(json.dumps({"error": str(error)}))
else:
    decided = [policy.decide(obs, 0.1 * t).tolist() + policy.last_q.tolist() for t, obs in enumerate(observations)]
    print(json.dumps({"decided": decided, "torch": "torch" in sys.modules}))
"""


def test_a_model_runs_without_torch_as_it_does_with_it(tmp_path):
    """The file carries its numpy decision step, so a robot without torch runs it, bit for bit as with torch; a
    file exported before that says it needs torch and how to upgrade it."""
    import subprocess
    import sys

    from iltd3_nav.recovery import RecoveryConfig

    path = export_random_policy(tmp_path / "p.pt", seed=9, recovery=RecoveryConfig(stand_speed=1.0))
    obs = observations(40, seed=13)
    np.save(tmp_path / "obs.npy", obs)

    def without_torch(model):
        run = subprocess.run([sys.executable, "-c", NO_TORCH, str(model), str(tmp_path / "obs.npy")],
                             capture_output=True, text=True, check=True, timeout=120)
        return json.loads(run.stdout)

    ran = without_torch(path)
    assert ran["torch"] is False
    policy = NavigationPolicy.load(path)
    expected = [policy.decide(o, 0.1 * t).tolist() + policy.last_q.tolist() for t, o in enumerate(obs)]
    assert policy.recovery is not None and policy.recovering, "the test needs the rule to act"
    assert ran["decided"] == expected
    old = without_numpy_step(path, tmp_path / "old.pt")
    error = without_torch(old)["error"]
    assert "needs torch, which is not installed" in error and f"iltd3 export {old} -o NEW.pt" in error
    fused = NavigationPolicy.load(old)  # with torch: fused from the module at load, the same step
    assert [fused.decide(o, 0.1 * t).tolist() + fused.last_q.tolist() for t, o in enumerate(obs)] == expected


def test_the_engines_agree_through_the_history_bookkeeping(tmp_path):
    """40 Hz, 5 Hz and skipped steps, jitter, a gap longer than H periods and backward clock jumps."""
    path = export_random_policy(tmp_path / "p.pt", seed=3)
    ours, reference = NavigationPolicy.load(path), NavigationPolicy.load(path, engine="torchscript")
    assert (ours.engine, reference.engine) == ("numpy", "torchscript")
    rng = np.random.default_rng(4)
    stamp = 0.0
    for obs in observations(2000, seed=5):
        stamp += rng.choice([0.025, 0.1, 0.102, 0.2, 0.55, -1.0], p=[0.4, 0.3, 0.1, 0.1, 0.05, 0.05])
        action, expected_action = ours.decide(obs, stamp), reference.decide(obs, stamp)
        assert_same_decision(action, ours.last_q, expected_action, reference.last_q)


def test_a_q_tie_executes_the_first_proposal(tmp_path):
    actors, critic = il_td3_networks(seed=8)
    with torch.no_grad():
        critic.head[0].weight[:, -2:] = 0.0  # Q no longer depends on the action: every decision is a tie
    policy = NavigationPolicy.load(export_policy(tmp_path / "p.pt", algorithm="il-td3", actors=actors,
                                                 critic=critic, network=SMALL))
    obs = observations(10, seed=9)
    got = np.stack([policy.decide(o, 0.1 * t) for t, o in enumerate(obs)])
    assert np.all(policy.last_q[0] == policy.last_q[1])
    np.testing.assert_allclose(got, reference_decisions(actors[:1], None, obs, SMALL.history), atol=1e-6)


def test_a_head_the_numpy_step_does_not_implement_needs_the_torchscript_engine(tmp_path):
    actors, critic = il_td3_networks(seed=1)
    actors[0].head.append(torch.nn.Tanh())
    path = export_policy(tmp_path / "p.pt", algorithm="il-td3", actors=actors, critic=critic, network=SMALL)
    with pytest.raises(ModelError, match=r"Tanh layer.*engine='torchscript'"):
        NavigationPolicy.load(path)
    assert NavigationPolicy.load(path, engine="torchscript").decide(observations(1)[0], 0.0).shape == (2,)


class StandingStep:
    """A decision step whose proposal is always to stand (v = v_min) turning slowly, as a stuck clone would
    (or always ``proposal``, normalised)."""

    def __init__(self, inner, proposal=(-1.0, 0.3)):
        self.inner, self.proposal = inner, np.array(proposal, np.float32)

    def initial_state(self):
        return self.inner.initial_state()

    def __call__(self, obs, state, step):
        _, state, q = self.inner(obs, state, step)
        return self.proposal.copy(), state, q


def test_a_model_trained_with_the_recovery_rule_carries_it_at_any_scan_rate(tmp_path):
    from iltd3_nav.recovery import RecoveryConfig

    path = export_random_policy(tmp_path / "r.pt", recovery=RecoveryConfig())
    policy = NavigationPolicy.load(path)
    assert policy.metadata["format_version"] == 3 and policy.metadata["recovery"] == RecoveryConfig().to_dict()
    policy._decision = StandingStep(policy._decision)
    ranges = np.where(np.arange(360) < 180, 0.4, 4.0)  # near on the right (bearings -pi..0), open on the left
    scan = (ranges, -math.pi, 2 * math.pi / 360, 0.1, 10.0)
    jitter = np.random.default_rng(0).uniform(-0.004, 0.004, 104)
    commands = [policy.act(*scan, pose=(0, 0, 0), goal=(3, 0), stamp=k * 0.025 + jitter[k])  # 40 Hz, 2.6 s
                for k in range(104)]
    turning = [k for k, (v, w) in enumerate(commands) if w == pytest.approx(policy.limits.w_max)]
    assert turning == list(range(36, 96)), "0.9 s standing, then 1.5 s turning left in place, timed on the steps"
    assert all(v == 0.0 for v, _ in commands) and not policy.recovering
    assert commands[-1][1] == pytest.approx(0.3 * policy.limits.w_max), "then the proposals again"
    policy.act(*scan, pose=(0, 0, 0), goal=(3, 0), stamp=3.35)
    assert policy.recovering, "standing since the 2.4 s step: the next recovery"
    policy.reset()
    assert not policy.recovering
    assert policy.act(*scan, pose=(0, 0, 0), goal=(3, 0), stamp=0.0)[1] == pytest.approx(0.3)

    driving = NavigationPolicy.load(path)
    driving._decision = StandingStep(driving._decision, proposal=(0.5, 0.0))
    held = [driving.act(*scan, pose=(0, 0, 0), goal=(3, 0), stamp=k * 0.025, held=True) for k in range(40)]
    assert [k for k, (_, w) in enumerate(held) if w == pytest.approx(driving.limits.w_max)] == [36, 37, 38, 39], (
        "an e-stop holding the robot for 0.9 s counts as standing")
    driving.reset()
    assert all(v > 0.0 for v, _ in (driving.act(*scan, pose=(0, 0, 0), goal=(3, 0), stamp=k * 0.025)
                                    for k in range(40)))

    plain = export_random_policy(tmp_path / "plain.pt")
    assert NavigationPolicy.load(plain).metadata["format_version"] == 2, "older runtimes still load it"
    older = tmp_path / "v2.pt"
    rewrite_metadata(plain, older, drop=("recovery",))
    assert NavigationPolicy.load(older).recovery is None, "format 2 files have no rule"


def test_a_fixed_proposal_executes_that_actor_and_the_critic_still_scores_both(tmp_path):
    """The ablation behind ``iltd3 evaluate --proposal``: Q is the same, the action is the chosen actor's, and
    the critic's choice is always one of the two."""
    path = export_random_policy(tmp_path / "p.pt", seed=5)
    best, il, td3 = (NavigationPolicy.load(path, proposal=k) for k in (None, 0, 1))
    differ = 0
    for t, obs in enumerate(observations(300, seed=6)):
        actions = [policy.decide(obs, 0.1 * t) for policy in (best, il, td3)]
        np.testing.assert_array_equal(il.last_q, best.last_q)
        np.testing.assert_array_equal(td3.last_q, best.last_q)
        np.testing.assert_array_equal(actions[0], actions[1 + int(np.argmax(best.last_q))])
        differ += not np.allclose(actions[1], actions[2])
    assert differ > 250  # two different actors


def test_a_fixed_proposal_needs_an_il_td3_model_and_the_numpy_engine(tmp_path):
    with pytest.raises(ModelError, match="its td3 policy executes its one proposal"):
        NavigationPolicy.load(export_random_policy(tmp_path / "td3.pt", algorithm="td3"), proposal=0)
    path = export_random_policy(tmp_path / "p.pt")
    for wrong in (2, -1, True, 1.0):
        with pytest.raises(ValueError, match=r"has proposals 0-1"):
            NavigationPolicy.load(path, proposal=wrong)
    with pytest.raises(ValueError, match="engine='numpy'"):
        NavigationPolicy.load(path, engine="torchscript", proposal=0)
