"""The rotate recovery a policy carries: when it starts, how it turns, that it is rate-independent and resets."""

import numpy as np
import pytest

from iltd3_nav.recovery import RecoveryConfig, RotateRecovery
from iltd3_nav.sim.robot import ActionLimits

STAND = np.array([[-1.0, 0.2]], np.float32)  # v = v_min: standing, whatever the turn
DRIVE = np.array([[0.0, 0.2]], np.float32)  # v = 0.25 m/s


def open_on(side: str) -> np.ndarray:
    """Normalised observation with everything near (0.5 m) except free sectors on the left or right half."""
    obs = np.full((1, 38), 0.1, np.float32)
    if side == "left":
        obs[0, 18:36] = 1.0  # sectors 18-35: bearings 0..pi (left)
    else:
        obs[0, 0:18] = 1.0
    return obs


def drive(rule: RotateRecovery, proposals: list[np.ndarray], obs: np.ndarray, period: float):
    out = [rule(p, obs, k * period) for k, p in enumerate(proposals)]
    return np.array([e[0] for e, _ in out]), np.array([a[0] for _, a in out])


@pytest.mark.parametrize("side, turn", [("left", 1.0), ("right", -1.0)])
def test_standing_for_stuck_time_starts_turning_in_place_towards_the_open_side(side, turn):
    executed, active = drive(RotateRecovery(1), [STAND] * 40, open_on(side), 0.1)
    # the 10th standing step (t = 0.9 s) starts 15 steps (1.5 s) of turning in place at full rate
    assert active.tolist() == [False] * 9 + [True] * 15 + [False] * 9 + [True] * 7
    assert np.allclose(executed[active], [-1.0, turn]) and np.allclose(executed[~active], STAND)


@pytest.mark.parametrize("v_min", [-0.5, 0.0])
def test_turning_in_place_never_reverses(v_min):
    """A model that may reverse (v_min < 0) still turns in place: v = 0, not full speed backwards."""
    limits = ActionLimits(v_min, 0.5, 1.0)
    standing = limits.to_normalized(0.0, 0.0)[None].astype(np.float32)
    executed, active = drive(RotateRecovery(1, limits=limits), [standing] * 12, open_on("left"), 0.1)
    assert active[-1] and limits.to_si(executed[-1]) == pytest.approx((0.0, 1.0))


def test_reversing_is_not_standing():
    limits = ActionLimits(-0.5, 0.5, 1.0)
    backwards = limits.to_normalized(-0.5, 0.0)[None].astype(np.float32)
    executed, active = drive(RotateRecovery(1, limits=limits), [backwards] * 30, open_on("left"), 0.1)
    assert not active.any() and np.array_equal(executed, np.concatenate([backwards] * 30))


def test_the_rule_keeps_time_not_steps():
    at_10hz = drive(RotateRecovery(1), [STAND] * 30, open_on("left"), 0.1)[1]
    at_40hz = drive(RotateRecovery(1), [STAND] * 120, open_on("left"), 0.025)[1]
    starts = [np.flatnonzero(a)[0] * p for a, p in ((at_10hz, 0.1), (at_40hz, 0.025))]
    assert starts == pytest.approx([0.9, 0.9]) and at_40hz.sum() * 0.025 == pytest.approx(1.5)


def test_moving_proposals_are_never_overridden_and_a_move_restarts_the_count():
    proposals = ([STAND] * 9 + [DRIVE]) * 5  # one standing step short of the 10 that start a recovery
    executed, active = drive(RotateRecovery(1), proposals, open_on("left"), 0.1)
    assert not active.any() and np.array_equal(executed, np.concatenate(proposals))


def test_reset_forgets_a_robot_and_only_that_one():
    rule = RotateRecovery(2, RecoveryConfig(stuck_time=0.2, recovery_time=1.0))
    obs = np.repeat(open_on("right"), 2, axis=0)
    for k in range(3):
        _, active = rule(np.repeat(STAND, 2, axis=0), obs, k * 0.1)
    assert active.all()
    rule.reset(np.array([True, False]))
    _, active = rule(np.repeat(STAND, 2, axis=0), obs, 0.3)
    assert active.tolist() == [False, True]


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_standing_band_is_strict_in_the_proposals_precision(dtype):
    """stand_speed itself drives, the next number below it in the proposals' precision stands (numpy compares
    an array with a Python float in the array's dtype)."""
    edge = dtype(RotateRecovery(1).limits.to_normalized(RecoveryConfig().stand_speed, 0.0)[0])
    for v, recovers in ((edge, False), (np.nextafter(edge, dtype(-np.inf)), True)):
        proposal = np.array([[v, 0.2]], dtype)
        _, active = drive(RotateRecovery(1), [proposal] * 12, open_on("left"), 0.1)
        assert active.any() == recovers


def test_a_batch_decides_for_each_robot_as_its_own_rule_would():
    """Training steps many robots per call, the runtime one: the same proposals, stamps and holds give the same
    actions, whether batched or one rule per robot."""
    rng = np.random.default_rng(3)
    steps, robots = 80, 5
    proposals = np.where(rng.random((steps, robots, 1)) < 0.8, STAND, DRIVE).astype(np.float32)
    obs = rng.uniform(0.0, 1.0, (robots, 38)).astype(np.float32)
    held = rng.random((steps, robots)) < 0.1
    stamps = np.arange(steps)[:, None] * rng.uniform(0.03, 0.2, robots)  # each robot at its own rate
    batch, alone = RotateRecovery(robots), [RotateRecovery(1) for _ in range(robots)]
    acted = 0
    for k in range(steps):
        executed, active = batch(proposals[k], obs, stamps[k], held=held[k])
        acted += int(active.sum())
        for i, rule in enumerate(alone):
            one, chosen = rule(proposals[k, i:i + 1], obs[i:i + 1], float(stamps[k, i]), held=held[k, i:i + 1])
            assert np.array_equal(one[0], executed[i]) and chosen[0] == active[i]
    assert 0 < acted < steps * robots  # the rule acted, and not throughout


def test_config_round_trips_and_refuses_nonsense():
    config = RecoveryConfig(stand_speed=0.02, stuck_time=2.0, recovery_time=1.0, side_range=2.5)
    assert RecoveryConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ValueError, match="invalid recovery"):
        RecoveryConfig(recovery_time=0.0)


def test_the_rule_judges_the_proposal_not_the_noise_added_to_what_is_executed():
    rng = np.random.default_rng(0)
    rule = RotateRecovery(1)
    for k in range(10):
        noisy = np.clip(STAND + rng.normal(0, 0.5, (1, 2)), -1, 1).astype(np.float32)  # often "moving"
        executed, active = rule(STAND, open_on("left"), k * 0.1, noisy)
        assert np.array_equal(executed, [[-1.0, 1.0]] if k == 9 else noisy) and active[0] == (k == 9)


def test_a_held_step_counts_as_standing_whatever_the_proposal():
    """A safety layer (the navigator's e-stop) holding a driving proposal: the robot stands, so the rule turns
    it away after stuck_time instead of letting it propose into the obstacle for ever."""
    held, free = RotateRecovery(1), RotateRecovery(1)
    out = [held(DRIVE, open_on("left"), k * 0.1, held=np.array([True])) for k in range(12)]
    assert [active[0] for _, active in out] == [False] * 9 + [True] * 3
    assert np.allclose(out[9][0], [[-1.0, 1.0]]) and np.array_equal(out[8][0], DRIVE)
    assert not any(free(DRIVE, open_on("left"), k * 0.1, held=np.array([False]))[1][0] for k in range(12))


@pytest.mark.parametrize("period", [0.1, 0.05, 0.025, 1 / 30])
def test_stamps_summed_from_periods_keep_the_control_step_grid(period):
    """A clock that adds its period each step (0.1 summed nine times is 0.8999999999999999) starts the recovery at
    the 0.9 s step and turns exactly 1.5 s worth of steps: a threshold reached a rounding error early counts."""
    rule, now, active = RotateRecovery(1), 0.0, []
    for _ in range(round(4.0 / period)):
        active.append(bool(rule(STAND, open_on("left"), now)[1][0]))
        now += period
    first = np.flatnonzero(active)[0]
    assert first == round(0.9 / period) and sum(active[first:first + round(2.0 / period)]) == round(1.5 / period)


@pytest.mark.parametrize("config, turn", [(RecoveryConfig(), -1.0), (RecoveryConfig(side_range=10.0), 1.0)])
def test_the_open_side_is_judged_on_ranges_capped_at_side_range(config, turn):
    """Left: 12 sectors at 5 m and 6 at 0.5 m; right: all 18 at 2.5 m. Capped at 3 m the right is more open
    (45 m against 39 m); uncapped (side_range 10 m) the left (63 m)."""
    obs = np.full((1, 38), 0.5, np.float32)  # 2.5 m everywhere
    obs[0, 18:30], obs[0, 30:36] = 1.0, 0.1
    executed, active = drive(RotateRecovery(1, config), [STAND] * 10, obs, 0.1)
    assert active[-1] and executed[-1, 1] == turn


def test_a_tie_between_the_sides_turns_left():
    executed, active = drive(RotateRecovery(1), [STAND] * 10, np.full((1, 38), 0.4, np.float32), 0.1)
    assert active[-1] and executed[-1, 1] == 1.0


def test_a_clock_that_jumps_back_counts_standing_from_the_earlier_stamp():
    """Sim time reset or a bag replayed from its start: standing counts from the earliest stamp seen, so the
    recovery does not wait for the clock to catch up with the stamp standing started at."""
    rule = RotateRecovery(1)
    for now in (5.0, 5.1):
        rule(STAND, open_on("left"), now)
    active = [rule(STAND, open_on("left"), k * 0.1)[1][0] for k in range(12)]
    assert active == [False] * 9 + [True] * 3
