"""The navigator's safety layer without ROS: watchdog, goal state machine, limits, e-stop, scan inspection."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from iltd3_nav.safety import (
    SafetyConfig,
    ScanReport,
    State,
    Supervisor,
    arc_clearance,
    clamp_limits,
    inspect_scan,
)
from iltd3_nav.sim.robot import ActionLimits

CLEAR = ScanReport(usable=360, ahead=math.inf, behind=math.inf, sees_behind=True)
FULL_SPEED = lambda pose, goal: (10.0, -10.0)  # noqa: E731  (a policy that always asks for too much)


def ring(beams: int = 360, distance: float = 3.0, fov: float = 2 * math.pi) -> dict:
    """Scan geometry + ranges of a lidar centred on the robot seeing a wall at ``distance`` everywhere."""
    return dict(ranges=np.full(beams, distance), angle_min=-fov / 2, angle_increment=fov / beams,
                range_min=0.1, range_max=10.0)


def navigating(config: SafetyConfig | None = None, now: float = 0.0) -> Supervisor:
    sup = Supervisor(config or SafetyConfig())
    sup.set_goal(5.0, 0.0)
    sup.on_odometry(now, 0.0, 0.0, 0.0)
    sup.on_scan(now)
    return sup


# --- scan inspection ---------------------------------------------------------------------------------

def test_inspect_scan_finds_nearest_return_in_each_corridor():
    scan = ring(360, 3.0)
    scan["ranges"][180] = 0.4  # straight ahead (bearing 0)
    scan["ranges"][0] = 0.7  # straight behind
    scan["ranges"][90] = 0.2  # to the right: outside both corridors
    report = inspect_scan(**scan, stop_half_width=0.15)
    assert report.problem is None and report.usable == 360
    assert report.ahead == pytest.approx(0.4)
    assert report.behind == pytest.approx(0.7)
    assert report.sees_behind


def test_inspect_scan_lateral_offset_decides_corridor_membership():
    scan = ring(360, 3.0)
    scan["ranges"][190] = 0.5  # 10 deg left: y = 0.087 m, inside a 0.15 m half width, outside 0.05 m
    assert inspect_scan(**scan, stop_half_width=0.15).ahead == pytest.approx(0.5 * math.cos(math.radians(10)))
    assert inspect_scan(**scan, stop_half_width=0.05).ahead > 2.9


def test_inspect_scan_applies_yaw_offset():
    scan = ring(360, 3.0)
    scan["ranges"][0] = 0.4  # behind in the lidar frame, ahead once the lidar is mounted backwards
    assert inspect_scan(**scan, stop_half_width=0.15, yaw_offset=math.pi).ahead == pytest.approx(0.4)


def test_inspect_scan_encodings():
    scan = ring(4, 3.0)  # bearings -180, -90, 0, 90 deg
    scan["ranges"] = np.array([np.nan, np.nan, -np.inf, np.nan])
    report = inspect_scan(**scan, stop_half_width=0.15)
    assert report.usable == 1 and report.ahead == pytest.approx(0.1)  # -inf: too close -> range_min
    scan["ranges"] = np.array([np.nan, np.nan, 0.0, np.nan])
    assert inspect_scan(**scan, stop_half_width=0.15).problem == "scan has no usable beams"
    assert inspect_scan(**scan, stop_half_width=0.15, zero_means="too_close").ahead == pytest.approx(0.1)
    assert inspect_scan(**scan, stop_half_width=0.15, zero_means="no_return").ahead == pytest.approx(10.0)


@pytest.mark.parametrize(("change", "problem"), [
    (dict(ranges=np.array([])), "scan has no beams"),
    (dict(angle_increment=0.0), "bad scan angles"),
    (dict(angle_min=math.nan), "bad scan angles"),
    (dict(angle_increment=1e308), "bad scan angles"),  # finite, but the last bearing overflows
    (dict(range_min=-1.0), "bad scan limits"),
    (dict(range_max=0.05), "bad scan limits"),
    (dict(range_max=math.nan), "bad scan limits"),
    (dict(ranges=np.full(360, math.nan)), "scan has no usable beams"),
])
def test_inspect_scan_flags_unusable_scans(change, problem):
    assert inspect_scan(**{**ring(), **change}, stop_half_width=0.15).problem.startswith(problem)


def test_front_only_lidar_does_not_see_behind():
    report = inspect_scan(**ring(270, 3.0, fov=math.radians(270)), stop_half_width=0.15)
    assert report.problem is None and not report.sees_behind


def test_rear_beams_that_are_all_invalid_do_not_see_behind():
    """A 360-degree lidar whose rear 120 degrees return only NaN (a mount that blocks them) is blind behind: the
    robot must not reverse into what it cannot see."""
    scan = ring(360, 3.0)
    bearings = scan["angle_min"] + np.arange(360) * scan["angle_increment"]
    scan["ranges"][np.abs(np.abs(bearings) - math.pi) < math.radians(60)] = np.nan
    report = inspect_scan(**scan, stop_half_width=0.2, stop_distance=0.3)
    assert report.problem is None and not report.sees_behind
    decision = navigating(SafetyConfig(limits=ActionLimits(-0.2, 0.5, 1.0))).decide(0.0, report, lambda *_: (-0.2, 0.0))
    assert (decision.v, decision.state) == (0.0, State.BLOCKED)


def test_the_stop_band_reaches_returns_near_a_lidar_mounted_behind_the_base_centre():
    """A lidar 0.25 m behind the centre sees a wall 0.52 m away, 0.27 m ahead of the centre less the band's
    geometry: inside the 0.3 m stop distance, so forward motion stops (the cut of far returns counts the offset)."""
    report = inspect_scan(**ring(360, 0.52), stop_half_width=0.2, stop_distance=0.3, lidar_x_offset=-0.25)
    assert report.ahead == pytest.approx(0.232, abs=0.002)
    decision = navigating(SafetyConfig(stop_distance=0.3)).decide(0.0, report, lambda *_: (0.4, 0.0))
    assert (decision.v, decision.state) == (0.0, State.BLOCKED)


def obstacle_scan(*points: tuple[float, float], beams: int = 1800) -> dict:
    """A 360-degree lidar at the origin seeing open space (8 m) except one return at each (x, y) (lidar frame)."""
    scan = ring(beams, 8.0)
    for x, y in points:
        beam = round((math.atan2(y, x) - scan["angle_min"]) / scan["angle_increment"]) % beams
        scan["ranges"][beam] = math.hypot(x, y)
    return scan


def test_inspect_scan_applies_the_lidar_x_offset():
    scan = obstacle_scan((0.15, 0.0), (-0.1, 0.0))  # 0.15 m ahead of and 0.1 m behind the lidar
    at_centre = inspect_scan(**scan, stop_half_width=0.2)
    assert (at_centre.ahead, at_centre.behind) == pytest.approx((0.15, 0.1))
    forward = inspect_scan(**scan, stop_half_width=0.2, lidar_x_offset=0.2)  # lidar 0.2 m ahead of the centre
    assert (forward.ahead, forward.behind) == pytest.approx((0.1, 7.8), abs=0.01)  # both are ahead of the centre
    assert forward.clearance(0.3, 0.0, 0.2, 0.3) == pytest.approx(0.1)
    rear = inspect_scan(**scan, stop_half_width=0.2, lidar_x_offset=-0.2)  # lidar 0.2 m behind the centre
    assert (rear.ahead, rear.behind) == pytest.approx((7.8, 0.05), abs=0.01)
    assert inspect_scan(**scan, stop_half_width=0.2, lidar_x_offset=math.nan).problem.startswith("bad lidar")


def test_inspect_scan_with_stop_distance_keeps_only_the_returns_that_can_matter():
    scan = obstacle_scan((0.25, 0.0), (0.4, 0.3), (0.5, -0.5))
    full = inspect_scan(**scan, stop_half_width=0.2)
    near = inspect_scan(**scan, stop_half_width=0.2, stop_distance=0.3)
    assert full.points[0].size == 1800 and near.points[0].size == 2  # 0.25 m and 0.5 m away; 0.71 m is cut
    assert near.ahead == full.ahead == pytest.approx(0.25)
    for v, w in [(0.3, 0.0), (0.3, 1.0), (0.1, -1.0), (-0.2, 0.4)]:
        assert near.clearance(v, w, 0.2, 0.3) == full.clearance(v, w, 0.2, 0.3)


def swept_reference(px: float, py: float, v: float, w: float, half_width: float, reach: float) -> float:
    """Brute force: step the robot along the arc of (v, w) and report the travel at which the point first
    crosses the robot's lateral axis within half_width of the base centre (inf: not within reach)."""
    s = np.linspace(0.0, reach, 6_001)
    theta = s * (w / abs(v))  # heading after travelling s (w t with t = s / |v|)
    if w == 0.0:
        cx, cy = np.sign(v) * s, np.zeros_like(s)
    else:
        radius = v / w
        cx, cy = radius * np.sin(theta), radius * (1.0 - np.cos(theta))
    dx, dy = px - cx, py - cy
    along = dx * np.cos(theta) + dy * np.sin(theta)  # the point in the robot frame at each step
    lateral = -dx * np.sin(theta) + dy * np.cos(theta)
    crossing = np.flatnonzero((np.sign(along[:-1]) != np.sign(along[1:])) & (np.abs(lateral[1:]) <= half_width))
    crossing = crossing[along[crossing] != 0.0]  # on the axis at the start: not ahead (as x > 0 straight)
    return float(s[crossing[0] + 1]) if crossing.size else math.inf


@pytest.mark.parametrize(("v", "w"), [(0.4, 0.0), (0.4, 0.8), (0.3, -1.0), (0.05, 1.0), (0.01, -1.0),
                                      (-0.2, 0.0), (-0.2, 0.5), (-0.1, -1.0), (0.4, 1e-12)],
                         ids=lambda value: f"{value:g}")
def test_arc_clearance_matches_a_brute_force_sweep(v, w):
    rng = np.random.default_rng(7)
    h, reach = 0.2, 0.3
    x, y = rng.uniform(-0.6, 0.6, 250), rng.uniform(-0.6, 0.6, 250)
    compared = 0
    for px, py in zip(x, y, strict=True):
        expected = swept_reference(px, py, v, w, h, reach)
        got = arc_clearance(np.array([px]), np.array([py]), v, w, h, reach)
        if abs(expected - reach) < 2e-3 or abs(got - reach) < 2e-3:
            continue  # on the edge of reach: the sampling decides
        lateral_edge = [arc_clearance(np.array([px]), np.array([py]), v, w, h + d, reach) for d in (-2e-3, 2e-3)]
        if lateral_edge[0] != lateral_edge[1]:
            continue  # on the edge of the band
        assert got == pytest.approx(expected, abs=1e-4), (px, py)  # the sampling step is 5e-5 m
        compared += 1
    assert compared > 220
    hits = [arc_clearance(np.array([px]), np.array([py]), v, w, h, reach) < reach for px, py in zip(x, y, strict=True)]
    assert sum(hits) >= 5  # the sample does exercise blocking
    assert arc_clearance(x, y, v, w, h, reach) == min(
        arc_clearance(np.array([px]), np.array([py]), v, w, h, reach) for px, py in zip(x, y, strict=True))


def test_straight_arc_is_the_old_corridor():
    rng = np.random.default_rng(3)
    x, y = rng.uniform(-1.0, 1.0, 5000), rng.uniform(-1.0, 1.0, 5000)
    lane = np.abs(y) <= 0.2
    ahead, behind = x[lane & (x > 0)], -x[lane & (x < 0)]
    nearest = [ahead[ahead < 0.3].min(), behind[behind < 0.3].min()]
    assert arc_clearance(x, y, 0.4, 0.0, 0.2, 0.3) == nearest[0]
    assert arc_clearance(x, y, -0.4, 0.0, 0.2, 0.3) == nearest[1]
    assert arc_clearance(x, y, 0.4, 1e-7, 0.2, 0.3) == pytest.approx(nearest[0], abs=1e-6)
    assert arc_clearance(x, y, 0.0, 1.0, 0.2, 0.3) == math.inf  # turning in place sweeps nothing


@settings(max_examples=300, deadline=None)
@given(v=st.floats(-1.0, 1.0), w=st.floats(-2.0, 2.0), seed=st.integers(0, 2**32 - 1),
       scale=st.sampled_from([0.05, 0.5, 5.0]))
def test_every_command_gets_a_clearance_and_a_bounded_decision(v, w, seed, scale):
    rng = np.random.default_rng(seed)
    x, y = rng.normal(0.0, scale, 50), rng.normal(0.0, scale, 50)
    clearance = arc_clearance(x, y, v, w, 0.2, 0.3)
    assert clearance == math.inf or 0.0 < clearance <= 0.3
    report = ScanReport(50, math.inf, math.inf, True, points=(x, y))
    limits = ActionLimits(-1.0, 1.0, 2.0)
    decision = navigating(SafetyConfig(limits=limits)).decide(0.0, report, lambda *_: (v, w))
    assert decision.w == w and (decision.v == v or (decision.v == 0.0 and decision.state == State.BLOCKED))
    assert decision.v == 0.0 or clearance == math.inf


def test_emergency_stop_follows_the_commanded_arc():
    sup = navigating(SafetyConfig(stop_distance=0.3, stop_half_width=0.2))
    # Front left, 0.22 m to the side: outside the straight corridor, on the path of a left turn (R = 0.5 m).
    report = inspect_scan(**obstacle_scan((0.15, 0.22)), stop_half_width=0.2, stop_distance=0.3)
    assert report.ahead == math.inf
    left = sup.decide(0.0, report, lambda *_: (0.4, 0.8))
    assert (left.state, left.v, left.w) == (State.BLOCKED, 0.0, 0.8)  # turning stays allowed
    assert sup.decide(0.0, report, lambda *_: (0.4, 0.0)).state == State.NAVIGATING  # straight misses it
    assert sup.decide(0.0, report, lambda *_: (0.4, -0.8)).v == 0.4  # so does a right turn
    # Dead ahead at 0.25 m: blocks going straight, not a tight left turn whose band passes beside it.
    narrow = SafetyConfig(stop_distance=0.3, stop_half_width=0.05)
    report = inspect_scan(**obstacle_scan((0.25, 0.0)), stop_half_width=0.05, stop_distance=0.3)
    assert navigating(narrow).decide(0.0, report, lambda *_: (0.4, 0.0)).state == State.BLOCKED
    assert navigating(narrow).decide(0.0, report, lambda *_: (0.3, 1.0)).v == 0.3  # R = 0.3 m


def test_reversing_follows_the_arc_too():
    config = SafetyConfig(limits=ActionLimits(-0.2, 0.5, 1.0), stop_distance=0.3, stop_half_width=0.2)
    # Behind right: reversing with w > 0 swings the robot's rear that way (heading turns left while backing).
    report = inspect_scan(**obstacle_scan((-0.15, -0.22)), stop_half_width=0.2, stop_distance=0.3)
    assert report.behind == math.inf and report.sees_behind
    assert navigating(config).decide(0.0, report, lambda *_: (-0.2, 0.4)).state == State.BLOCKED
    assert navigating(config).decide(0.0, report, lambda *_: (-0.2, -0.4)).v == -0.2


# --- goal state machine and watchdog ----------------------------------------------------------------

def test_idle_without_goal_and_policy_not_called():
    sup = Supervisor(SafetyConfig())
    sup.on_odometry(0.0, 0.0, 0.0, 0.0)
    sup.on_scan(0.0)
    decision = sup.decide(0.0, CLEAR, lambda *_: pytest.fail("policy must not run without a goal"))
    assert (decision.v, decision.w, decision.state, decision.active) == (0.0, 0.0, State.IDLE, False)
    assert sup.status() == {"state": "idle", "distance": None, "detail": "no goal", "goal": None,
                            "goal_frame": None}
    sup.set_goal(2.0, -1.5, "odom")
    assert (sup.status()["goal"], sup.status()["goal_frame"]) == ([2.0, -1.5], "odom")


def test_navigating_clamps_to_limits():
    limits = ActionLimits(0.0, 0.3, 0.8)
    decision = navigating(SafetyConfig(limits=limits)).decide(0.0, CLEAR, FULL_SPEED)
    assert decision.state == State.NAVIGATING and decision.active
    assert (decision.v, decision.w) == (0.3, -0.8)
    assert decision.distance == pytest.approx(5.0)


def test_policy_receives_pose_and_goal():
    seen = []
    sup = navigating()
    sup.on_odometry(0.0, 1.0, 2.0, 0.5)
    sup.decide(0.0, CLEAR, lambda pose, goal: seen.append((pose, goal)) or (0.1, 0.0))
    assert seen == [((1.0, 2.0, 0.5), (5.0, 0.0))]


def test_goal_reached_is_sticky_until_a_new_goal():
    sup = navigating(SafetyConfig(goal_tolerance=0.3))
    sup.on_odometry(0.0, 4.8, 0.0, 0.0)
    reached = sup.decide(0.0, CLEAR, FULL_SPEED)
    assert (reached.state, reached.v, reached.w, reached.changed) == (State.REACHED, 0.0, 0.0, True)
    sup.on_odometry(0.1, 0.0, 0.0, 0.0)  # pushed away: still reached, not restarted
    assert sup.decide(0.1, CLEAR, FULL_SPEED).state == State.REACHED
    sup.set_goal(0.0, 3.0)
    assert sup.decide(0.1, CLEAR, FULL_SPEED).state == State.NAVIGATING


def test_the_same_goal_again_is_a_no_op_while_pursued():
    sup = navigating(SafetyConfig(goal_tolerance=0.3))  # goal (5, 0), frame ""
    sup.decide(0.0, CLEAR, FULL_SPEED)
    assert not sup.set_goal(5.0, 0.0) and not sup.set_goal(5.03, -0.02)  # republished, double-clicked
    assert sup.goal == (5.0, 0.0)
    assert sup.set_goal(5.1, 0.0) and sup.goal == (5.1, 0.0)  # a different goal restarts
    assert sup.set_goal(5.1, 0.0, frame="map")  # so does one in another frame
    assert not sup.set_goal(5.1, 0.0, frame="map")
    blocked = ScanReport(360, ahead=0.1, behind=math.inf, sees_behind=True)
    assert sup.decide(0.0, blocked, FULL_SPEED).state == State.BLOCKED
    assert not sup.set_goal(5.1, 0.0, frame="map")  # whatever the state while the goal is active
    sup.cancel()
    assert sup.set_goal(5.1, 0.0, frame="map")  # after a cancel it is a new goal


def test_the_reached_goal_again_restarts_only_once_the_robot_is_away():
    sup = navigating(SafetyConfig(goal_tolerance=0.3))
    sup.on_odometry(0.0, 4.8, 0.0, 0.0)
    assert sup.decide(0.0, CLEAR, FULL_SPEED).state == State.REACHED
    assert not sup.set_goal(5.0, 0.0)  # still within the tolerance: it would be reached at once
    assert sup.decide(0.0, CLEAR, FULL_SPEED).changed is False
    sup.on_odometry(0.1, 4.0, 0.0, 0.0)  # pushed away
    sup.on_scan(0.1)
    assert sup.set_goal(5.0, 0.0)
    assert sup.decide(0.1, CLEAR, FULL_SPEED).state == State.NAVIGATING


def test_same_goal_distance_is_at_most_half_the_goal_tolerance():
    sup = navigating(SafetyConfig(goal_tolerance=0.04))
    assert sup.set_goal(5.03, 0.0)  # 3 cm: a different goal when 4 cm counts as reached
    assert not sup.set_goal(5.04, 0.0)


def test_cancel_goes_idle():
    sup = navigating()
    sup.cancel()
    assert sup.decide(0.0, CLEAR, FULL_SPEED).state == State.IDLE
    with pytest.raises(ValueError, match="finite"):
        sup.set_goal(math.nan, 0.0)


@pytest.mark.parametrize(("odom_t", "scan_t", "detail"), [
    (0.0, 0.9, "no odometry for more than 0.5 s"),
    (0.9, 0.0, "no scan for more than 0.5 s"),
])
def test_stale_input_stops_and_recovers(odom_t, scan_t, detail):
    sup = navigating()
    sup.on_odometry(odom_t, 0.0, 0.0, 0.0)
    sup.on_scan(scan_t)
    stale = sup.decide(1.0, CLEAR, FULL_SPEED)
    assert (stale.state, stale.detail, stale.v, stale.w) == (State.STALE_INPUT, detail, 0.0, 0.0)
    assert stale.active  # a goal is still pending: zeros keep going out
    sup.on_odometry(1.0, 0.0, 0.0, 0.0)
    sup.on_scan(1.0)
    assert sup.decide(1.0, CLEAR, FULL_SPEED).state == State.NAVIGATING


def test_a_clock_that_steps_back_stops_until_fresh_input():
    sup = navigating(now=100.0)
    assert sup.decide(100.0, CLEAR, FULL_SPEED).state == State.NAVIGATING
    stop = sup.watchdog(3.0)  # NTP or a restarted /clock: the inputs' ages say nothing any more
    assert (stop.state, stop.v, stop.w) == (State.STALE_INPUT, 0.0, 0.0)
    assert "clock went back" in stop.detail
    assert sup.watchdog(99.8) is None  # a step back within the timeout is only jitter
    sup.on_odometry(3.0, 0.0, 0.0, 0.0)
    sup.on_scan(3.0)
    assert sup.decide(3.0, CLEAR, FULL_SPEED).state == State.NAVIGATING


def test_waiting_for_odometry():
    sup = Supervisor(SafetyConfig())
    sup.set_goal(1.0, 1.0)
    sup.on_scan(0.0)
    assert sup.decide(0.0, CLEAR, FULL_SPEED).detail == "waiting for odometry"


def test_watchdog_fires_only_when_stale_with_an_active_goal():
    sup = navigating()
    assert sup.watchdog(0.4) is None
    stop = sup.watchdog(0.6)
    assert (stop.state, stop.v, stop.w, stop.changed) == (State.STALE_INPUT, 0.0, 0.0, True)
    assert not sup.watchdog(0.7).changed  # logged once per change, not per tick
    sup.cancel()
    cancelled = sup.watchdog(5.0)  # the stop goes out once at once, then the idle robot is left alone
    assert (cancelled.state, cancelled.v, cancelled.changed, cancelled.active) == (State.IDLE, 0.0, True, False)
    assert sup.watchdog(5.1) is None
    assert Supervisor(SafetyConfig()).watchdog(0.0) is None


def test_bad_scan_and_bad_odometry_are_errors_that_recover():
    sup = navigating()
    bad = ScanReport(0, 0.0, 0.0, False, "scan has no usable beams")
    assert sup.decide(0.0, bad, FULL_SPEED).state == State.ERROR
    sup.on_odometry(0.0, math.nan, 0.0, 0.0)
    assert sup.decide(0.0, CLEAR, FULL_SPEED).detail == "odometry pose is not finite"
    sup.on_odometry(0.0, 0.0, 0.0, 0.0)
    assert sup.decide(0.0, CLEAR, FULL_SPEED).state == State.NAVIGATING


def test_policy_failures_stop_the_robot():
    def broken(pose, goal):
        raise RuntimeError("tensor shape mismatch")

    sup = navigating()
    failed = sup.decide(0.0, CLEAR, broken)
    assert (failed.state, failed.v, failed.w) == (State.ERROR, 0.0, 0.0)
    assert "tensor shape mismatch" in failed.detail
    for command in ((math.nan, 0.0), (0.1, math.nan), (0.1, math.inf)):
        nan = sup.decide(0.0, CLEAR, lambda *_, command=command: command)
        assert (nan.state, nan.detail, nan.v, nan.w) == (State.ERROR, "policy returned a non-finite command", 0.0, 0.0)


def test_changed_flag_marks_state_transitions_only():
    sup = navigating()
    flags = [sup.decide(0.0, CLEAR, FULL_SPEED).changed for _ in range(3)]
    assert flags == [True, False, False]
    no_beams = ScanReport(0, 0.0, 0.0, False, "scan has no usable beams")
    errors = [sup.decide(0.0, no_beams, FULL_SPEED), sup.decide(0.0, CLEAR, lambda *_: (math.nan, 0.0))]
    assert [(e.state, e.changed) for e in errors] == [(State.ERROR, True), (State.ERROR, True)]  # another reason


# --- emergency stop and acceleration limits ---------------------------------------------------------

def test_obstacle_ahead_blocks_forward_but_allows_turning():
    sup = navigating(SafetyConfig(stop_distance=0.3))
    near = ScanReport(360, ahead=0.2, behind=math.inf, sees_behind=True)
    decision = sup.decide(0.0, near, lambda *_: (0.4, 0.7))
    assert (decision.state, decision.v, decision.w, decision.held) == (State.BLOCKED, 0.0, 0.7, True)
    assert sup.decide(0.0, CLEAR, lambda *_: (0.4, 0.7)).held is False
    bad = ScanReport(0, 0.0, 0.0, False, "scan has no usable beams")
    assert sup.decide(0.0, bad, lambda *_: (0.4, 0.7)).held is None, "no command of the policy went through"


class RecordingPolicy:
    """``NavigationPolicy.act``'s signature: always drives ahead, and keeps what each call was given."""

    def __init__(self) -> None:
        self.calls: list[dict] = []

    def act(self, ranges, angle_min, angle_increment, range_min, range_max, pose, goal, stamp, **options):
        self.calls.append(dict(pose=pose, goal=goal, stamp=stamp, **options))
        return 0.4, 0.0


def test_drive_inspects_proposes_and_tells_the_policy_it_was_held():
    sup, policy = navigating(SafetyConfig(stop_distance=0.3)), RecordingPolicy()
    wall = ring(distance=0.5)
    geometry = tuple(wall[k] for k in ("angle_min", "angle_increment", "range_min", "range_max"))
    options = dict(lidar_x_offset=-0.25, yaw_offset=0.0, zero_means="no_return", above_max_means="invalid")
    first = sup.drive(0.0, wall["ranges"], geometry, policy, stamp=7.0, **options)
    # the lidar 0.25 m behind the base centre puts the wall 0.25 m in front of it: within the stop distance
    assert (first.state, first.v) == (State.BLOCKED, 0.0)
    second = sup.drive(0.1, wall["ranges"], geometry, policy, stamp=7.1, **options)
    assert second.state == State.BLOCKED
    assert [call["held"] for call in policy.calls] == [False, True]  # the second proposal knows of the first hold
    assert policy.calls[0] == dict(pose=(0.0, 0.0, 0.0), goal=(5.0, 0.0), stamp=7.0, held=False, **options)
    clear = sup.drive(0.2, wall["ranges"], geometry, policy, stamp=7.2)  # the lidar at the base centre: 0.5 m
    assert (clear.state, clear.v, policy.calls[-1]["held"]) == (State.NAVIGATING, 0.4, True)
    assert sup.held is False


def test_drive_turns_an_unreadable_scan_into_a_stop():
    sup, policy = navigating(), RecordingPolicy()
    decision = sup.drive(0.0, np.array(["not", "ranges"]), (0.0, 0.1, 0.1, 10.0), policy, stamp=0.0)
    assert (decision.state, decision.v, decision.w) == (State.ERROR, 0.0, 0.0)
    assert decision.detail.startswith("unreadable scan:") and not policy.calls


def test_reversing_needs_a_clear_and_visible_rear():
    config = SafetyConfig(limits=ActionLimits(-0.2, 0.5, 1.0), stop_distance=0.3)
    back = lambda *_: (-0.2, 0.0)  # noqa: E731
    sup = navigating(config)
    ahead_blocked = ScanReport(360, ahead=0.1, behind=math.inf, sees_behind=True)
    assert sup.decide(0.0, ahead_blocked, back).v == -0.2  # backing away from an obstacle is fine
    blind = ScanReport(270, ahead=math.inf, behind=math.inf, sees_behind=False)
    assert (sup.decide(0.0, blind, back).v, sup.decide(0.0, blind, back).state) == (0.0, State.BLOCKED)
    wall_behind = ScanReport(360, ahead=math.inf, behind=0.2, sees_behind=True)
    assert sup.decide(0.0, wall_behind, back).v == 0.0


def test_acceleration_limits_ramp_commands_but_not_stops():
    config = SafetyConfig(max_linear_accel=1.0, max_angular_accel=2.0)
    sup = navigating(config)
    first = sup.decide(0.0, CLEAR, FULL_SPEED)  # no previous command, no interval yet: the robot stands
    assert (first.v, first.w) == (0.0, 0.0)
    bad = ScanReport(0, 0.0, 0.0, False, "scan has no usable beams")
    assert sup.decide(0.0, bad, FULL_SPEED).v == 0.0  # a fault stops at once, whatever the ramp
    ramp = []
    for step in range(1, 4):
        sup.on_odometry(0.1 * step, 0.0, 0.0, 0.0)
        sup.on_scan(0.1 * step)
        ramp.append(sup.decide(0.1 * step, CLEAR, FULL_SPEED))
    assert [d.v for d in ramp] == pytest.approx([0.1, 0.2, 0.3])
    assert [d.w for d in ramp] == pytest.approx([-0.2, -0.4, -0.6])
    near = ScanReport(360, ahead=0.1, behind=math.inf, sees_behind=True)
    assert sup.decide(0.35, near, FULL_SPEED).v == 0.0  # the e-stop is not smoothed


def test_a_policy_braking_is_ramped_too():
    sup = navigating(SafetyConfig(max_linear_accel=1.0))
    speeds = []
    for step, wanted in enumerate([0.5] * 8 + [0.0]):
        sup.on_odometry(0.1 * step, 0.0, 0.0, 0.0)
        sup.on_scan(0.1 * step)
        speeds.append(sup.decide(0.1 * step, CLEAR, lambda *_, wanted=wanted: (wanted, 0.0)).v)
    assert speeds[-2:] == pytest.approx([0.5, 0.4])  # the policy's stop is a ramp; the e-stop's is not (above)


def test_a_clock_step_back_within_stale_timeout_never_leaves_the_limits():
    """A clock corrected back by 0.1 s with acceleration limits on: the step spans no negative time (a negative
    one turned a standing robot's command into v = -0.1 on a base that cannot reverse)."""
    sup = navigating(SafetyConfig(max_linear_accel=1.0, max_angular_accel=1.0))
    for t in (0.0, 0.1, 0.2, 0.3):
        sup.on_odometry(t, 0.0, 0.0, 0.0)
        sup.on_scan(t)
        sup.decide(t, CLEAR, lambda *_: (0.0, 0.0))  # standing
    back = sup.decide(0.2, CLEAR, lambda *_: (0.0, 0.0))
    assert (back.v, back.w) == (0.0, 0.0)


def test_a_goal_after_an_idle_spell_without_scans_ramps_up_from_standing():
    """The first command after a pause longer than stale_timeout (lidar off while idle) ramps over the usual
    interval between commands, not over the pause: a standing robot must not jump to speed."""
    sup = navigating(SafetyConfig(max_linear_accel=0.5, max_angular_accel=1.0))
    for step in range(5):  # 10 Hz decisions, then the goal is cancelled and the scans stop
        sup.on_odometry(0.1 * step, 0.0, 0.0, 0.0)
        sup.on_scan(0.1 * step)
        sup.decide(0.1 * step, CLEAR, FULL_SPEED)
    sup.cancel()
    assert sup.watchdog(0.45).v == 0.0
    sup.set_goal(5.0, 0.0)
    sup.on_odometry(60.0, 0.0, 0.0, 0.0)
    sup.on_scan(60.0)
    after = sup.decide(60.0, CLEAR, FULL_SPEED)
    assert (after.v, after.w) == pytest.approx((0.05, -0.1))  # 0.5 m/s^2 and 1 rad/s^2 over 0.1 s


def test_commands_further_apart_than_stale_timeout_still_ramp_up():
    """control_mode period with a control period (0.1 s) above stale_timeout (0.08 s) on fresh scans: each step
    spans at most stale_timeout, and the robot gets going."""
    sup = navigating(SafetyConfig(stale_timeout=0.08, max_linear_accel=0.5))
    speeds = []
    for step in range(12):
        sup.on_odometry(0.1 * step, 0.0, 0.0, 0.0)
        sup.on_scan(0.1 * step)
        speeds.append(sup.decide(0.1 * step, CLEAR, FULL_SPEED).v)
    assert speeds[0] == 0.0 and speeds[1:4] == pytest.approx([0.04, 0.08, 0.12])


@settings(max_examples=300, deadline=None)
@given(v=st.floats(allow_nan=True, allow_infinity=True), w=st.floats(allow_nan=True, allow_infinity=True),
       ahead=st.floats(0.0, 10.0), now=st.floats(0.0, 100.0), accel=st.sampled_from([0.0, 0.5]))
def test_every_decision_is_finite_and_within_limits(v, w, ahead, now, accel):
    limits = ActionLimits(-0.1, 0.4, 0.9)
    sup = navigating(SafetyConfig(limits=limits, max_linear_accel=accel, max_angular_accel=accel), now)
    scan = ScanReport(100, ahead=ahead, behind=ahead, sees_behind=True)
    d = sup.decide(now, scan, lambda *_: (v, w))
    assert math.isfinite(d.v) and math.isfinite(d.w)
    assert limits.v_min <= d.v <= limits.v_max and abs(d.w) <= limits.w_max
    if ahead < sup.config.stop_distance:
        assert d.v <= 0.0


# --- configuration ----------------------------------------------------------------------------------

def test_clamp_limits_narrows_never_widens():
    model = ActionLimits(-0.2, 0.5, 1.0)
    assert clamp_limits(model, 0.0, 0.0) == model
    assert clamp_limits(model, 0.3, 2.0) == ActionLimits(-0.2, 0.3, 1.0)
    assert clamp_limits(model, 0.1, 0.5) == ActionLimits(-0.1, 0.1, 0.5)
    with pytest.raises(ValueError, match="bad action limits"):
        clamp_limits(ActionLimits(0.1, 0.5, 1.0), 0.05, 0.0)
    for bad in (-0.3, math.nan, math.inf):  # none of them may silently mean "the model's limit"
        with pytest.raises(ValueError, match="must be a number >= 0"):
            clamp_limits(model, bad, 0.0)
        with pytest.raises(ValueError, match="max_angular_velocity"):
            clamp_limits(model, 0.0, bad)


@pytest.mark.parametrize("bad", [dict(stale_timeout=0.0), dict(goal_tolerance=-1.0),
                                 dict(stop_distance=math.nan), dict(max_linear_accel=-1.0)])
def test_config_rejects_bad_values(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        SafetyConfig(**bad)
