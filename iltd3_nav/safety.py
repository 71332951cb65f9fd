"""What stands between the policy and the motors: input watchdog, goal state machine, command limits, e-stop.

ROS-free so every rule is unit-testable; the navigator node (``iltd3_nav.nodes.navigator``) only feeds it
messages and publishes what it decides. Rules (Nav2's velocity smoother and collision monitor are the bar):

- Every output is finite and inside the limits, whatever the policy or the inputs do.
- Stale scan or odometry (older than ``stale_timeout``), a scan with bad geometry or no usable beams,
  a non-finite pose, a policy that raises or returns NaN: command zero and say why in the state.
  The state is recomputed on every decision, so the node recovers by itself when good input returns.
- Emergency stop: a valid beam inside the band the robot would sweep along the commanded arc (v, w) in its
  direction of travel (``stop_distance`` of travel of the base centre, ``2 * stop_half_width`` wide, with the
  lidar ``lidar_x_offset`` ahead of the base centre) stops linear motion in that direction; turning in place
  stays allowed. Reversing needs usable beams behind the robot: a lidar that does not see backwards never
  reverses blind.
- Optional acceleration limits smooth the policy's commands; stops (faults, e-stop, goal reached, cancel) are
  applied at once, because a smoothed stop is a late stop.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from iltd3_nav.perception import (
    AboveMaxMeaning,
    ZeroMeaning,
    beam_directions,
    classify_ranges,
    scan_geometry_problem,
)
from iltd3_nav.sim.robot import ActionLimits

if TYPE_CHECKING:
    from iltd3_nav.runtime import NavigationPolicy

REAR_HALF_ANGLE = math.radians(30.0)
"""Beams within this angle of straight back count as seeing behind the robot (needed to reverse)."""
SAME_GOAL_DISTANCE = 0.05
"""m (at most half the goal tolerance): a goal this close to the one being pursued, in the same frame, is the
same goal; sending it again changes nothing (RViz double clicks, goal publishers that repeat at 1 Hz)."""
STRAIGHT_CURVATURE = 1e-9
"""1/m: a commanded arc flatter than this (radius above 1e9 m) is checked as a straight corridor."""


class State(StrEnum):
    """Navigator states, as published on the status topic."""

    IDLE = "idle"
    NAVIGATING = "navigating"
    REACHED = "reached"
    BLOCKED = "blocked"
    STALE_INPUT = "stale-input"
    ERROR = "error"


AT_REST = (State.IDLE, State.REACHED)
"""States without a goal being pursued: no command goes out for them but the one stop when they begin."""


@dataclass(frozen=True)
class SafetyConfig:
    """Safety and goal parameters (the node maps its ROS parameters onto these; units SI)."""

    limits: ActionLimits = field(default_factory=ActionLimits)
    stale_timeout: float = 0.5
    goal_tolerance: float = 0.3
    stop_distance: float = 0.3
    stop_half_width: float = 0.2
    max_linear_accel: float = 0.0  # m/s^2; 0 disables limiting
    max_angular_accel: float = 0.0  # rad/s^2; 0 disables limiting

    def __post_init__(self) -> None:
        positive = {"stale_timeout": self.stale_timeout, "goal_tolerance": self.goal_tolerance}
        non_negative = {"stop_distance": self.stop_distance, "stop_half_width": self.stop_half_width,
                        "max_linear_accel": self.max_linear_accel, "max_angular_accel": self.max_angular_accel}
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a positive number, got {value}")
        for name, value in non_negative.items():
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a number >= 0, got {value}")


def clamp_limits(model: ActionLimits, max_linear: float, max_angular: float) -> ActionLimits:
    """The model's limits narrowed by the user's maxima (0 keeps the model's); never widened.

    Raises ValueError for a maximum that is negative or not a number (it must not read as "the model's"), and
    when the result is empty (e.g. a model whose v_min is above the user's v_max).
    """
    for name, value in (("max_linear_velocity", max_linear), ("max_angular_velocity", max_angular)):
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f"{name} must be a number >= 0 (0: the model's limit), got {value}")
    v_cap = model.v_max if max_linear <= 0.0 else min(model.v_max, max_linear)
    w_cap = model.w_max if max_angular <= 0.0 else min(model.w_max, max_angular)
    return ActionLimits(v_min=max(model.v_min, -v_cap), v_max=v_cap, w_max=w_cap)


@dataclass(frozen=True)
class ScanReport:
    """What the safety layer needs from one scan; ``problem`` is set when the scan must not be used."""

    usable: int
    ahead: float  # m to the nearest valid return inside the straight (w = 0) forward corridor (inf: none)
    behind: float  # same, backwards
    sees_behind: bool
    problem: str | None = None
    points: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False, compare=False)
    """x and y (m, base frame: origin at the base centre) of the valid returns the arc check may need (all of
    them, or those near enough to matter for ``inspect_scan``'s ``stop_distance``); None in a report built by
    hand, which then only knows the straight corridors ``ahead`` and ``behind``."""

    def clearance(self, v: float, w: float, half_width: float, reach: float) -> float:
        """m the base centre can travel along the arc of (v, w), in the direction of v, before the band of
        ``half_width`` around its path meets a return (inf: none within ``reach``; v = 0: inf)."""
        if v == 0.0:
            return math.inf
        if self.points is None:
            return self.ahead if v > 0.0 else self.behind
        return arc_clearance(*self.points, v, w, half_width, reach)


def arc_clearance(x: np.ndarray, y: np.ndarray, v: float, w: float, half_width: float, reach: float) -> float:
    """Travel (m, along the path of the base centre) on the arc of (v, w) until the robot's cross-section
    sweeps one of the points (x, y) (base frame); inf when none is swept within ``reach``.

    The cross-section is the segment of half width ``half_width`` through the base centre, perpendicular to
    the heading; straight ahead this is the rectangle 0 < x < reach, |y| <= half_width. Reversing is driving
    forward along the mirror image (x -> -x, same w / v). Points farther than reach + half_width from the
    base centre cannot be swept within reach, so the trigonometry runs on the few near ones only.
    """
    if v == 0.0:
        return math.inf
    h = half_width
    r2 = x * x + y * y
    near = r2 <= (reach + h) ** 2
    x, y, r2 = x[near], y[near], r2[near]
    if x.size == 0:
        return math.inf
    if v < 0.0:
        x = -x
    k = w / v  # signed curvature of the path in the (mirrored) frame where it runs forward
    if not math.isfinite(k):  # |v| near 1e-308: turning in place
        return math.inf
    if k < 0.0:
        y, k = -y, -k  # right turns are mirrored left turns
    if k < STRAIGHT_CURVATURE:
        travel = x[(np.abs(y) <= h) & (x > 0.0)]
    else:
        # Centre of the turn at (0, R), R = 1/k. With q = (rho^2 - R^2) / (2R) for a point at rho from that
        # centre, the band R - h <= rho <= R + h reads h*h*k/2 - h <= q <= h + h*h*k/2 (stable for tiny k).
        q = 0.5 * k * r2 - y
        inner = 0.5 * k * h * h - h
        band = q <= h + 0.5 * k * h * h
        if k * h < 1.0:
            band &= q >= inner
        # A point's angle about the centre, from the start, is atan2(a, b) (the start is straight below it).
        a, b, q = k * x[band], 1.0 - k * y[band], q[band]
        sweep = k * reach  # the angle the robot turns through within reach
        if sweep <= math.pi and k * h <= 1.0:
            # The usual case: only points inside the swept sector (0, sweep] need their angle (a few).
            inside = (a > 0.0) & (a * math.cos(sweep) <= b * math.sin(sweep))
            travel = np.arctan2(a[inside], b[inside]) / k
        else:  # a tight turn: the sweep passes half a circle, or R < h
            angle = np.mod(np.arctan2(a, b), 2.0 * math.pi)
            if k * h > 1.0:  # R < h: the segment reaches past the centre, and its far end sweeps rho < h - R
                far = q < inner
                angle[far] = np.minimum(angle[far], np.mod(angle[far] - math.pi, 2.0 * math.pi))
            travel = angle[angle > 0.0] / k
    if travel.size == 0:
        return math.inf
    nearest = float(travel.min())
    return nearest if nearest <= reach else math.inf


@lru_cache(maxsize=64)
def rear_beams(beams: int, angle_min: float, angle_increment: float, yaw_offset: float) -> np.ndarray:
    """Which beams point within ``REAR_HALF_ANGLE`` of straight back (cached with the lidar's geometry)."""
    rear = beam_directions(beams, angle_min, angle_increment, yaw_offset)[0] <= -math.cos(REAR_HALF_ANGLE)
    rear.setflags(write=False)
    return rear


def inspect_scan(
    ranges: np.ndarray,
    angle_min: float,
    angle_increment: float,
    range_min: float,
    range_max: float,
    *,
    stop_half_width: float,
    stop_distance: float = math.inf,
    yaw_offset: float = 0.0,
    lidar_x_offset: float = 0.0,
    zero_means: ZeroMeaning = "invalid",
    above_max_means: AboveMaxMeaning = "no_return",
) -> ScanReport:
    """Usable beam count, the valid returns in the base frame (for ``ScanReport.clearance``) and the nearest
    one in the straight forward and backward corridors.

    With a finite ``stop_distance`` only returns within ``stop_distance + stop_half_width`` of the base centre
    are kept (no farther one can be swept within the stop distance; ``ahead``/``behind`` are inf beyond), which
    makes the scan check cheaper. ``lidar_x_offset``: m the lidar sits ahead of the base centre (the turning
    centre). Range encodings follow ``perception.classify_ranges`` (so -inf, "too close", counts as an obstacle
    at ``range_min``); a scan whose geometry or data the policy cannot use gets ``problem`` set.
    """
    r = np.asarray(ranges).reshape(-1)  # classify_ranges reads it in float32, LaserScan's precision
    problem = scan_geometry_problem(r.size, angle_min, angle_increment, range_min, range_max, lidar_x_offset,
                                    yaw_offset)
    if problem is None and not (stop_distance >= 0.0 and stop_half_width >= 0.0):
        problem = f"bad stop corridor (stop_distance={stop_distance}, stop_half_width={stop_half_width})"
    if problem is not None:
        return ScanReport(0, 0.0, 0.0, False, problem)

    distances = classify_ranges(r, range_min, range_max, min(range_max, 1e9),
                                zero_means=zero_means, above_max_means=above_max_means)
    usable = np.isfinite(distances)
    count = int(np.count_nonzero(usable))
    if count == 0:
        return ScanReport(0, 0.0, 0.0, False, "scan has no usable beams")
    geometry = (r.size, float(angle_min), float(angle_increment), float(yaw_offset))
    cos, sin = beam_directions(*geometry)
    sees_behind = bool(np.any(usable & rear_beams(*geometry)))
    # A return is at most |lidar_x_offset| farther from the base centre than from the lidar: this cut keeps
    # every return within stop_distance + stop_half_width of the base centre (distances is inf where unusable).
    cut = stop_distance + stop_half_width + abs(lidar_x_offset)
    keep = np.flatnonzero(distances <= cut if cut < math.inf else usable)
    d = distances[keep]
    x, y = d * cos[keep], d * sin[keep]
    if lidar_x_offset != 0.0:
        x += lidar_x_offset
    in_lane = np.abs(y) <= stop_half_width
    ahead, behind = x[in_lane & (x > 0.0)], -x[in_lane & (x < 0.0)]
    return ScanReport(
        usable=count,
        ahead=float(ahead.min()) if ahead.size else math.inf,
        behind=float(behind.min()) if behind.size else math.inf,
        sees_behind=sees_behind,
        points=(x, y),
    )


@dataclass(frozen=True)
class Decision:
    """One command and the state behind it. ``changed`` is true when state or detail differ from the last
    decision, so the node logs once per change, not per message."""

    v: float
    w: float
    state: State
    detail: str
    distance: float | None
    changed: bool

    @property
    def active(self) -> bool:
        """A goal is being pursued: commands go out on every decision (zeros included while faulted)."""
        return self.state not in AT_REST

    @property
    def held(self) -> bool | None:
        """Whether the e-stop held the policy's command (blocked) or let it through (navigating), for the policy's
        rotate recovery; None where no command of the policy went through the filter (a fault, goal reached, no
        goal), so the caller keeps what it knew."""
        if self.state in (State.NAVIGATING, State.BLOCKED):
            return self.state == State.BLOCKED
        return None


Proposal = Callable[[tuple[float, float, float], tuple[float, float]], tuple[float, float]]
"""The policy: (pose (x, y, yaw), goal (x, y)) -> (v, w) in SI units."""


class Supervisor:
    """Goal state machine and command filter. Feed it odometry and scans; ask it for decisions.

    Times are seconds on one clock (the node's, which is /clock under ``use_sim_time``).
    """

    def __init__(self, config: SafetyConfig) -> None:
        self.config = config
        self.goal: tuple[float, float] | None = None
        self._goal_frame = ""
        self._reached = False
        self._pose: tuple[float, float, float] | None = None
        self._odom_time = -math.inf
        self._odom_problem: str | None = None
        self._scan_time = -math.inf
        self._last: tuple[State, str] = (State.IDLE, "no goal")
        self._command = (0.0, 0.0, -math.inf)  # v, w, time of the last command sent
        self._interval = 0.0  # s between the last two commands sent while a goal was pursued (0: none yet)
        self.held = False
        """Whether the e-stop held the last policy command that went through the filter (``Decision.held``), for
        the policy's rotate recovery (``NavigationPolicy.act(held=)``); a new goal clears it."""

    # --- inputs -------------------------------------------------------------------------------------
    def set_goal(self, x: float, y: float, frame: str = "") -> bool:
        """Start (or restart) navigating to (x, y) in the odometry frame; True when that began a new episode.

        The goal being pursued again (same ``frame``, within ``SAME_GOAL_DISTANCE``) changes nothing and
        returns False; so does the goal just reached while the robot is still within ``goal_tolerance``
        (it would be reached at once). The reached goal sent again once the robot is farther away (pushed,
        drifted) restarts, so a goal publisher that repeats its goal brings the robot back.
        """
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"goal must be finite, got ({x}, {y})")
        if self.goal is not None and frame == self._goal_frame and math.hypot(
                x - self.goal[0], y - self.goal[1]) <= min(SAME_GOAL_DISTANCE, 0.5 * self.config.goal_tolerance):
            distance = self.distance
            if not self._reached or (distance is not None and distance <= self.config.goal_tolerance):
                return False
        self.goal = (float(x), float(y))
        self._goal_frame = frame
        self._reached = False
        self.held = False
        return True

    def cancel(self) -> None:
        self.goal = None
        self._reached = False

    def on_odometry(self, now: float, x: float, y: float, yaw: float) -> None:
        """Latest pose; a non-finite one is a fault until a finite one arrives."""
        if all(math.isfinite(v) for v in (x, y, yaw)):
            self._pose, self._odom_time, self._odom_problem = (x, y, yaw), now, None
        else:
            self._odom_problem = "odometry pose is not finite"

    def on_scan(self, now: float) -> None:
        """A scan arrived (good or bad: its content is judged in ``decide``)."""
        self._scan_time = now

    # --- outputs ------------------------------------------------------------------------------------
    @property
    def distance(self) -> float | None:
        """Distance (m) from the latest pose to the goal, or None without both."""
        if self.goal is None or self._pose is None:
            return None
        return math.hypot(self.goal[0] - self._pose[0], self.goal[1] - self._pose[1])

    def decide(self, now: float, scan: ScanReport, propose: Proposal) -> Decision:
        """The command for this control step: checks inputs, asks the policy only when all is well."""
        fault = self._precheck(now) or self._scan_fault(scan)
        if fault is not None:
            return self._stop(now, *fault)
        if self.distance <= self.config.goal_tolerance:
            self._reached = True
            return self._stop(now, State.REACHED, "goal reached")
        try:
            v, w = (float(c) for c in propose(self._pose, self.goal))
        except Exception as error:  # a policy failure must stop the robot, never kill the node
            return self._stop(now, State.ERROR, f"policy failed: {type(error).__name__}: {error}")
        if not (math.isfinite(v) and math.isfinite(w)):
            return self._stop(now, State.ERROR, "policy returned a non-finite command")
        return self._filter(now, v, w, scan)

    def drive(self, now: float, ranges: np.ndarray, geometry: tuple[float, float, float, float],
              policy: NavigationPolicy, stamp: float, *, lidar_x_offset: float = 0.0,
              yaw_offset: float = 0.0, zero_means: ZeroMeaning = "invalid",
              above_max_means: AboveMaxMeaning = "no_return") -> Decision:
        """One supervised control step on a raw scan, the navigator's and ``iltd3 evaluate --safety``'s alike:
        the scan is inspected for the e-stop, ``policy`` proposes from it (history time ``stamp``, told whether
        the e-stop held its last command), and the proposal is filtered. ``geometry`` is LaserScan's
        (angle_min, angle_increment, range_min, range_max); the keywords are the lidar's mounting and encodings
        (``perception.abstract_scan``)."""
        try:
            report = inspect_scan(ranges, *geometry, stop_half_width=self.config.stop_half_width,
                                  stop_distance=self.config.stop_distance, yaw_offset=yaw_offset,
                                  lidar_x_offset=lidar_x_offset, zero_means=zero_means,
                                  above_max_means=above_max_means)
        except Exception as error:  # last resort: nothing a driver sends may kill the node and leave v standing
            report = ScanReport(0, 0.0, 0.0, False, f"unreadable scan: {type(error).__name__}: {error}")
        return self.decide(now, report, lambda pose, goal: policy.act(
            ranges, *geometry, pose=pose, goal=goal, stamp=stamp, yaw_offset=yaw_offset,
            lidar_x_offset=lidar_x_offset, zero_means=zero_means, above_max_means=above_max_means,
            held=self.held))

    def watchdog(self, now: float) -> Decision | None:
        """For a timer: a stop decision when input went stale while a goal is active (scans drive
        ``decide``, so without this a vanished lidar would leave the last command standing), or once
        when the goal went away (cancel), so the stop goes out without waiting for a scan."""
        fault = self._precheck(now)
        if fault is None or (fault[0] in AT_REST and fault == self._last):
            return None
        return self._stop(now, *fault)

    def status(self) -> dict:
        """The last decision's state for the status topic: {"state", "distance", "detail", "goal", "goal_frame"};
        the goal pursued or reached ([x, y] and its frame, or None) tells a goal sender whether its goal was
        taken."""
        distance = self.distance
        goal = None if self.goal is None else list(self.goal)
        return {"state": str(self._last[0]), "distance": None if distance is None else round(distance, 3),
                "detail": self._last[1], "goal": goal, "goal_frame": None if goal is None else self._goal_frame}

    # --- internals ----------------------------------------------------------------------------------
    def _precheck(self, now: float) -> tuple[State, str] | None:
        """Goal and freshness checks shared by ``decide`` and ``watchdog``."""
        if self.goal is None:
            return State.IDLE, "no goal"
        if self._reached:
            return State.REACHED, "goal reached"
        if self._odom_problem is not None:
            return State.ERROR, self._odom_problem
        timeout = self.config.stale_timeout
        if self._pose is None:
            return State.STALE_INPUT, "waiting for odometry"
        for name, received in (("odometry", self._odom_time), ("scan", self._scan_time)):
            age = now - received
            if age > timeout:
                return State.STALE_INPUT, f"no {name} for more than {timeout:g} s"
            if age < -timeout:  # the clock stepped back (NTP, a restarted /clock): ages mean nothing now
                return State.STALE_INPUT, f"clock went back since the last {name}: waiting for a fresh one"
        return None

    @staticmethod
    def _scan_fault(scan: ScanReport) -> tuple[State, str] | None:
        return None if scan.problem is None else (State.ERROR, scan.problem)

    def _filter(self, now: float, v: float, w: float, scan: ScanReport) -> Decision:
        """Limits, then acceleration limits, then the emergency stop on the arc of the resulting (v, w)
        (which overrides smoothing)."""
        limits, config = self.config.limits, self.config
        v = min(max(v, limits.v_min), limits.v_max)
        w = min(max(w, -limits.w_max), limits.w_max)
        v_prev, w_prev, t_prev = self._command
        # One acceleration step spans the time since the last command (at most stale_timeout). After no goal or a
        # reached one (the first command, or a goal after an idle spell, perhaps without scans: the robot stood on
        # the zero sent last, however long ago) at most the usual interval between commands, so a standing robot
        # ramps up as it would have; before any such interval is known, the first command stays zero.
        elapsed = max(now - t_prev, 0.0)
        if self._last[0] in AT_REST:
            dt = min(elapsed, self._interval)
        else:
            dt = self._interval = min(elapsed, config.stale_timeout)
        if config.max_linear_accel > 0.0:
            v = v_prev + min(max(v - v_prev, -config.max_linear_accel * dt), config.max_linear_accel * dt)
        if config.max_angular_accel > 0.0:
            w = w_prev + min(max(w - w_prev, -config.max_angular_accel * dt), config.max_angular_accel * dt)
        state, detail = State.NAVIGATING, "navigating"
        reach, half_width = config.stop_distance, config.stop_half_width
        if v > 0.0 and scan.clearance(v, w, half_width, reach) < reach:
            state, detail, v = State.BLOCKED, "obstacle within stop distance ahead: forward motion stopped", 0.0
        elif v < 0.0 and not scan.sees_behind:
            state, detail, v = State.BLOCKED, "no usable beams behind: reversing refused", 0.0
        elif v < 0.0 and scan.clearance(v, w, half_width, reach) < reach:
            state, detail, v = State.BLOCKED, "obstacle within stop distance behind: reversing stopped", 0.0
        return self._emit(now, v, w, state, detail)

    def _stop(self, now: float, state: State, detail: str) -> Decision:
        return self._emit(now, 0.0, 0.0, state, detail)

    def _emit(self, now: float, v: float, w: float, state: State, detail: str) -> Decision:
        changed = (state, detail) != self._last
        self._last = (state, detail)
        self._command = (v, w, now)
        decision = Decision(v, w, state, detail, self.distance, changed)
        if decision.held is not None:
            self.held = decision.held
        return decision
