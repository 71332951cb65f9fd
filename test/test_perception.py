"""Perception: hand-computed sector cases, property tests over hostile scans, and every scan of three real lidars."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from iltd3_nav.perception import (
    ObservationSpec,
    ScanError,
    abstract_scan,
    classify_ranges,
    goal_features,
    normalize_observation,
    sector_centers,
    wrap_angle,
    yaw_from_quaternion,
)

FULL_CIRCLE = 2 * math.pi


def scan_with_obstacle(beams: int, bearing: float, distance: float, angle_min: float = -math.pi) -> np.ndarray:
    """A 360-degree scan that sees nothing (+inf) except one beam at ``bearing``."""
    ranges = np.full(beams, np.inf)
    increment = FULL_CIRCLE / beams
    index = round((wrap_angle(bearing - angle_min)) / increment) % beams
    ranges[index] = distance
    return ranges


# --- hand-computed cases -----------------------------------------------------------------------------

@pytest.mark.parametrize(
    ("bearing_deg", "sector"),
    [(5.0, 18), (-5.0, 17), (95.0, 27), (-95.0, 8), (179.0, 35), (-179.0, 0)],
)
def test_obstacle_lands_in_the_sector_of_its_bearing(bearing_deg: float, sector: int) -> None:
    ranges = scan_with_obstacle(1800, math.radians(bearing_deg), 1.25)
    out = abstract_scan(ranges, -math.pi, FULL_CIRCLE / 1800, 0.1, 10.0, max_range=5.0)
    assert out[sector] == pytest.approx(1.25)
    assert np.all(np.delete(out, sector) == 5.0)


def test_sector_centres_follow_the_documented_order() -> None:
    centres = np.degrees(sector_centers(36))
    assert centres[0] == pytest.approx(-175.0)
    assert centres[18] == pytest.approx(5.0)
    assert np.all(np.diff(centres) > 0)


def test_bearing_binning_ignores_where_the_scan_starts() -> None:
    """A driver starting at 0 rad (ranges 0..2pi) and one starting at -pi give the same sectors."""
    beams = 720
    rng = np.random.default_rng(1)
    bearings = -math.pi + np.arange(beams) * FULL_CIRCLE / beams
    ranges = rng.uniform(0.2, 6.0, beams)
    from_minus_pi = abstract_scan(ranges, -math.pi, FULL_CIRCLE / beams, 0.1, 8.0, max_range=5.0)
    shifted = np.roll(ranges, -beams // 2)  # the same world, scan starting at bearing 0
    assert bearings[beams // 2] == pytest.approx(0.0)
    from_zero = abstract_scan(shifted, 0.0, FULL_CIRCLE / beams, 0.1, 8.0, max_range=5.0)
    np.testing.assert_allclose(from_zero, from_minus_pi)


def test_wrap_around_at_pi_is_continuous() -> None:
    """Beams just either side of +-pi fall into the last and the first sector."""
    ranges = np.array([1.0, 2.0])
    out = abstract_scan(ranges, math.pi - 0.01, 0.02, 0.1, 10.0, max_range=5.0)  # second beam at -pi + 0.01
    assert out[35] == pytest.approx(1.0)
    assert out[0] == pytest.approx(2.0)


def test_yaw_offset_rotates_the_bearing() -> None:
    """A lidar mounted 90 deg to the left sees the robot's front at its own -90 deg."""
    ranges = scan_with_obstacle(360, math.radians(-85.0), 0.8)
    out = abstract_scan(ranges, -math.pi, FULL_CIRCLE / 360, 0.05, 10.0, max_range=5.0, yaw_offset=math.pi / 2)
    assert out[18] == pytest.approx(0.8)  # robot bearing +5 deg


def test_reversed_increment_for_an_upside_down_mount() -> None:
    """angle_min = +pi with a negative increment sweeps clockwise; bearings still decide the sector."""
    beams = 360
    ranges = np.full(beams, np.inf)
    ranges[95] = 0.6  # bearing pi - 95 deg = +85 deg
    out = abstract_scan(ranges, math.pi, -FULL_CIRCLE / beams, 0.05, 10.0, max_range=5.0)
    assert out[26] == pytest.approx(0.6)  # [80, 90) deg
    assert np.count_nonzero(out < 5.0) == 1


def test_range_encodings_follow_rep117_and_the_chosen_defaults() -> None:
    raw = np.array([np.inf, -np.inf, np.nan, 0.0, 12.0, 0.05, -1.0, 2.0])
    got = classify_ranges(raw, range_min=0.1, range_max=10.0, max_range=5.0)
    expected = np.array([5.0, 0.1, np.inf, np.inf, 5.0, np.inf, np.inf, 2.0], dtype=np.float32)
    np.testing.assert_array_equal(got, expected)
    zero_free = classify_ranges(raw, 0.1, 10.0, 5.0, zero_means="no_return", above_max_means="invalid")
    assert zero_free[0] == 5.0 and zero_free[3] == 5.0 and zero_free[4] == np.inf
    assert classify_ranges(raw, 0.1, 10.0, 5.0, zero_means="too_close")[3] == np.float32(0.1)
    beyond = classify_ranges(raw, 0.1, 10.0, max_range=15.0)  # P_max past the sensor: no return is P_max
    assert beyond[0] == 15.0 and beyond[4] == 15.0 and beyond[7] == 2.0


def test_a_zero_range_is_the_drivers_code_even_where_range_min_is_zero() -> None:
    """range_min = 0 must not make 0.0 a distance: a scan of error codes has no usable beam, not an obstacle
    at the lidar (the navigator would turn on it, or stand behind it for good)."""
    raw = np.array([0.0, 0.0, 1.5, 0.0], dtype=np.float32)
    np.testing.assert_array_equal(classify_ranges(raw, 0.0, 10.0, 5.0), [np.inf, np.inf, 1.5, np.inf])
    assert classify_ranges(raw, 0.0, 10.0, 5.0, zero_means="no_return")[0] == 5.0
    assert classify_ranges(raw, 0.0, 10.0, 5.0, zero_means="too_close")[0] == 0.0


def test_uncovered_and_all_invalid_sectors_get_their_documented_values() -> None:
    beams = 100  # 100 beams over [-45, +45) deg: only sectors 13..22 are covered
    ranges = np.full(beams, 3.0)
    ranges[:12] = np.nan  # [-45, -34.2) deg: sector 13 ([-50, -40)) entirely invalid
    out = abstract_scan(ranges, -math.pi / 4, (math.pi / 2) / beams, 0.1, 10.0, max_range=5.0)
    covered = np.arange(13, 23)
    assert out[13] == pytest.approx(0.1)  # invalid_value default: range_min (conservative)
    np.testing.assert_allclose(out[covered[1:]], 3.0)
    assert np.all(np.delete(out, covered) == 5.0)  # uncovered_value default: max_range
    custom = abstract_scan(ranges, -math.pi / 4, (math.pi / 2) / beams, 0.1, 10.0, max_range=5.0,
                           uncovered_value=0.0, invalid_value=2.5)
    assert custom[13] == 2.5 and custom[0] == 0.0


def test_max_range_defaults_to_range_max_and_caps() -> None:
    ranges = np.full(360, 7.0)
    assert np.all(abstract_scan(ranges, -math.pi, FULL_CIRCLE / 360, 0.1, 8.0) == 7.0)
    assert np.all(abstract_scan(ranges, -math.pi, FULL_CIRCLE / 360, 0.1, 8.0, max_range=3.5) == 3.5)


def test_batched_scans_match_single_scans() -> None:
    rng = np.random.default_rng(7)
    batch = rng.uniform(0.0, 12.0, (5, 1800))
    batch[rng.random(batch.shape) < 0.1] = np.nan
    together = abstract_scan(batch, -math.pi, FULL_CIRCLE / 1800, 0.1, 10.0, max_range=5.0)
    one_by_one = [abstract_scan(row, -math.pi, FULL_CIRCLE / 1800, 0.1, 10.0, max_range=5.0) for row in batch]
    np.testing.assert_array_equal(together, np.stack(one_by_one))


@pytest.mark.parametrize(
    "geometry",
    [
        dict(ranges=np.array([]), angle_increment=0.01),
        dict(ranges=np.ones(10), angle_increment=0.0),
        dict(ranges=np.ones(10), angle_increment=float("nan")),
        dict(ranges=np.ones(10), angle_increment=0.01, range_max=0.0),
        dict(ranges=np.ones(10), angle_increment=0.01, range_min=1.0, range_max=1.0),
        dict(ranges=np.ones(10), angle_increment=0.01, range_min=-0.1),
        dict(ranges=np.ones(10), angle_increment=1e308),  # the last bearing overflows to inf
        dict(ranges=np.ones(10), angle_increment=0.01, yaw_offset=float("nan")),  # every sector unseen: open
        dict(ranges=np.ones(10), angle_increment=0.01, max_range=0.0),
        dict(ranges=np.ones(10), angle_increment=0.01, max_range=float("inf")),
        dict(ranges=np.ones(10), angle_increment=0.01, sectors=0),
    ],
)
def test_unusable_geometry_raises_a_scan_error(geometry: dict) -> None:
    args = dict(angle_min=-1.0, range_min=0.1, range_max=10.0) | geometry
    with pytest.raises(ScanError):
        abstract_scan(args.pop("ranges"), **args)


def test_beams_exactly_at_the_sensor_limits_are_distances() -> None:
    """Only values below range_min are invalid and only values above range_max are "no return": a beam reading
    range_min or range_max exactly is that distance (values exact in float32, as LaserScan carries them)."""
    at_limits = np.array([0.125, 8.0], dtype=np.float32)
    np.testing.assert_array_equal(classify_ranges(at_limits, 0.125, 8.0, max_range=15.0), [0.125, 8.0])
    np.testing.assert_array_equal(classify_ranges(at_limits, 0.125, 8.0, 5.0, above_max_means="invalid"), [0.125, 5.0])
    out = abstract_scan(np.full(360, 0.125), -math.pi, FULL_CIRCLE / 360, 0.125, 8.0, max_range=5.0,
                        invalid_value=3.0)
    assert np.all(out == 0.125)  # an obstacle at range_min, not a sector of invalid beams


def test_a_single_beam_needs_no_increment() -> None:
    """One beam (a range finder through a range-to-scan converter, which writes angle_increment 0) has no
    spacing to check: it lands in its sector, and the others read as uncovered (max_range)."""
    out = abstract_scan(np.array([1.0]), 0.0, 0.0, 0.1, 10.0, max_range=5.0)
    assert out[18] == pytest.approx(1.0) and np.count_nonzero(out < 5.0) == 1


def test_one_lidar_geometry_is_binned_anew_for_each_yaw_offset_and_sector_count() -> None:
    """The binning is cached per geometry: a second mounting or sector count of the same lidar must not reuse
    the first one's sectors."""
    ranges = scan_with_obstacle(720, math.radians(5.0), 1.5)
    geometry = (-math.pi, FULL_CIRCLE / 720, 0.1, 10.0)
    for lidar_x_offset in (0.0, 0.1):  # the centred lidar's cached layout and the offset one's cached directions
        def seen(bearing: float, offset: float = lidar_x_offset) -> float:  # from the centre, for a 1.5 m return
            return math.hypot(1.5 * math.cos(bearing) + offset, 1.5 * math.sin(bearing))

        straight = abstract_scan(ranges, *geometry, max_range=5.0, lidar_x_offset=lidar_x_offset)
        assert straight[18] == pytest.approx(seen(math.radians(5.0))) and np.count_nonzero(straight < 5.0) == 1
        turned = abstract_scan(ranges, *geometry, max_range=5.0, lidar_x_offset=lidar_x_offset, yaw_offset=math.pi)
        assert turned[0] == pytest.approx(seen(math.radians(185.0))) and np.count_nonzero(turned < 5.0) == 1
        coarse = abstract_scan(ranges, *geometry, max_range=5.0, lidar_x_offset=lidar_x_offset, sectors=8)
        assert coarse.shape == (8,) and coarse[4] == pytest.approx(seen(math.radians(5.0)))
        assert np.count_nonzero(coarse < 5.0) == 1


def test_a_rotated_lidar_ahead_of_the_base_centre_is_seen_from_the_centre() -> None:
    """Both parts of the mounting at once: a lidar 0.2 m ahead of the centre and turned 90 deg left sees the
    robot's front at its own -90 deg; the obstacle 1 m from it there is 1.2 m ahead of the centre."""
    ranges = scan_with_obstacle(1800, math.radians(-90.0), 1.0)
    out = abstract_scan(ranges, -math.pi, FULL_CIRCLE / 1800, 0.1, 10.0, max_range=5.0, yaw_offset=math.pi / 2,
                        lidar_x_offset=0.2)
    assert out[18] == pytest.approx(1.2)
    assert np.all(np.delete(out, 18) == 5.0)
    alone = np.where(np.isinf(ranges), np.nan, ranges * 4.9)  # one return among invalid beams, 4.9 m from the lidar
    far = abstract_scan(alone, -math.pi, FULL_CIRCLE / 1800, 0.1, 10.0, max_range=5.0, yaw_offset=math.pi / 2,
                        lidar_x_offset=0.2)
    assert far[18] == 5.0  # 5.1 m from the centre: capped at P_max


def test_a_lidar_offset_moves_returns_but_not_the_directions_without_one() -> None:
    """A beam without a return keeps its bearing from the lidar: a 90-degree lidar ahead of the centre that sees
    nothing covers the sectors it covers when centred, no fewer (the uncovered ones read uncovered_value)."""
    beams = 90  # [-45, +45) deg: sectors 13..22
    geometry = (-math.pi / 4, (math.pi / 2) / beams, 0.1, 10.0)
    nothing = np.full(beams, np.inf)
    centred = abstract_scan(nothing, *geometry, max_range=5.0, uncovered_value=0.0)
    assert np.array_equal(np.flatnonzero(centred), np.arange(13, 23))
    np.testing.assert_array_equal(abstract_scan(nothing, *geometry, max_range=5.0, uncovered_value=0.0,
                                                lidar_x_offset=0.2), centred)


def test_yaw_from_quaternion_is_the_heading_whatever_the_tilt() -> None:
    for yaw in (0.0, 0.4, -1.2, 2.9, -2.9):
        assert yaw_from_quaternion(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)) == pytest.approx(yaw)
        roll = 0.3  # the base rolled on uneven ground: q = q_yaw * q_roll, the heading is still yaw
        x, y = math.cos(yaw / 2) * math.sin(roll / 2), math.sin(yaw / 2) * math.sin(roll / 2)
        z, w = math.sin(yaw / 2) * math.cos(roll / 2), math.cos(yaw / 2) * math.cos(roll / 2)
        assert yaw_from_quaternion(x, y, z, w) == pytest.approx(yaw)


def test_goal_features_in_the_robot_frame() -> None:
    distance, angle = goal_features(1.0, 1.0, math.pi / 2, 1.0, 3.0)
    assert distance == pytest.approx(2.0) and angle == pytest.approx(0.0)
    distance, angle = goal_features(0.0, 0.0, math.pi / 2, 1.0, 0.0)  # goal to the robot's right
    assert angle == pytest.approx(-math.pi / 2)
    _, behind = goal_features(0.0, 0.0, 0.0, -1.0, 0.0)
    assert -math.pi <= behind < math.pi
    distances, angles = goal_features(np.zeros(3), np.zeros(3), np.zeros(3), np.array([1.0, 0, -1]), [0, 1, 0])
    np.testing.assert_allclose(distances, 1.0)
    np.testing.assert_allclose(angles, [0.0, math.pi / 2, -math.pi])


def test_normalised_observation_layout() -> None:
    spec = ObservationSpec(sectors=36, max_range=5.0, goal_distance_scale=10.0)
    obs = normalize_observation(np.full(36, 2.5), 20.0, -math.pi / 2, spec)
    assert obs.shape == (spec.size,) and obs.dtype == np.float32
    assert np.all(obs[:36] == 0.5) and obs[36] == 1.0 and obs[37] == pytest.approx(-0.5)
    batch = normalize_observation(np.ones((4, 36)), np.arange(4.0), np.zeros(4), spec)
    assert batch.shape == (4, 38)
    assert ObservationSpec.from_dict(spec.to_dict()) == spec
    with pytest.raises(ValueError, match="36 sectors"):
        normalize_observation(np.ones(12), 1.0, 0.0, spec)


def test_normalisation_keeps_every_entry_in_range() -> None:
    """Ranges beyond max_range (or negative) clip to [0, 1], distances beyond the scale to 1, and an unwrapped
    goal angle is wrapped before it is divided by pi: on the robot's scalar path and the batch path alike."""
    spec = ObservationSpec(sectors=4, max_range=5.0, goal_distance_scale=10.0)
    ranges = np.array([7.0, -1.0, 2.5, 5.0])
    expected = np.array([1.0, 0.0, 0.5, 1.0, 1.0, -0.5], dtype=np.float32)
    np.testing.assert_allclose(normalize_observation(ranges, 15.0, 1.5 * math.pi, spec), expected, atol=1e-6)
    batch = normalize_observation(np.stack([ranges, ranges]), np.array([15.0, 15.0]),
                                  np.array([1.5 * math.pi, -2.5 * math.pi]), spec)
    np.testing.assert_allclose(batch, [expected, expected], atol=1e-6)


def test_the_robots_scalar_path_gives_the_simulators_values() -> None:
    """The runtime passes Python floats (the scalar fast path); the simulator arrays: bit for bit the same
    observation, so a policy meets on the robot exactly the inputs it was evaluated on."""
    rng = np.random.default_rng(0)
    poses = rng.uniform(-20.0, 20.0, (2000, 5))
    poses[:, 2] = rng.uniform(-10.0, 10.0, 2000)  # unwrapped yaws too
    poses[0] = [1.0, 1.0, 0.0, -1.0, 1.0]  # goal straight behind: the bearing sits on the wrap boundary
    spec = ObservationSpec()
    sectors = rng.uniform(0.0, 6.0, (2000, 36))
    distances, angles = goal_features(*poses.T)
    batch = normalize_observation(sectors, distances, angles, spec)
    for pose, distance, angle, ranges, expected in zip(poses, distances, angles, sectors, batch, strict=True):
        scalar = goal_features(*map(float, pose))
        assert scalar == (distance, angle) and all(type(value) is float for value in scalar)
        assert np.array_equal(normalize_observation(ranges, *scalar, spec), expected)
    assert wrap_angle(3 * math.pi) == float(wrap_angle(np.array(3 * math.pi))) == -math.pi


# --- properties over hostile scans -------------------------------------------------------------------

hostile_values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.sampled_from([0.0, -0.0, np.inf, -np.inf, np.nan, -1.0]),
)


@settings(max_examples=300, deadline=None)
@given(
    ranges=hnp.arrays(np.float32, st.integers(1, 2000), elements=hostile_values),
    angle_min=st.floats(-10.0, 10.0),
    increment=st.floats(1e-4, 0.1) | st.floats(-0.1, -1e-4),
    range_min=st.floats(0.0, 0.5),
    span=st.floats(0.1, 50.0),
    max_range=st.none() | st.floats(0.2, 30.0),
    sectors=st.sampled_from([1, 8, 36, 72]),
    yaw_offset=st.floats(-7.0, 7.0),
    lidar_x_offset=st.just(0.0) | st.floats(-0.5, 0.5),
)
def test_output_is_always_finite_bounded_and_shaped(
    ranges, angle_min, increment, range_min, span, max_range, sectors, yaw_offset, lidar_x_offset
) -> None:
    range_max = range_min + span
    out = abstract_scan(ranges, angle_min, increment, range_min, range_max, sectors=sectors,
                        max_range=max_range, yaw_offset=yaw_offset, lidar_x_offset=lidar_x_offset)
    cap = range_max if max_range is None else max_range
    assert out.shape == (sectors,)
    assert np.all(np.isfinite(out))
    assert np.all((out >= 0.0) & (out <= cap))


@pytest.mark.parametrize(("bearing_deg", "sector", "seen"), [
    (0.0, 18, 1.2),  # straight ahead: 1 m from the lidar, 1.2 m from the base centre
    (180.0, 0, 0.8),  # straight behind
    (90.0, 25, math.hypot(0.2, 1.0)),  # to the left of the lidar is at 78.7 deg from the centre
])
def test_a_lidar_ahead_of_the_base_centre_is_seen_from_the_centre(bearing_deg, sector, seen) -> None:
    ranges = scan_with_obstacle(1800, math.radians(bearing_deg), 1.0)
    out = abstract_scan(ranges, -math.pi, FULL_CIRCLE / 1800, 0.1, 10.0, max_range=5.0, lidar_x_offset=0.2)
    assert out[sector] == pytest.approx(seen)
    assert np.all(np.delete(out, sector) == 5.0)


def test_lidar_offset_handles_batches_encodings_and_a_partial_field_of_view() -> None:
    rng = np.random.default_rng(3)
    scans = rng.uniform(0.05, 8.0, (3, 270)).astype(np.float32)  # a 270-degree lidar, returns beyond 5 m
    scans[0, :40] = np.nan
    scans[1, 100:] = np.inf
    scans[2, 10:20] = -np.inf
    geometry = (-0.75 * math.pi, 1.5 * math.pi / 270, 0.1, 10.0)
    offset = abstract_scan(scans, *geometry, max_range=5.0, lidar_x_offset=-0.15)
    assert offset.shape == (3, 36)
    np.testing.assert_array_equal(offset, [abstract_scan(s, *geometry, max_range=5.0, lidar_x_offset=-0.15)
                                           for s in scans])
    # a vanishing offset takes the same decisions as the centred lidar: covered, uncovered and invalid sectors
    np.testing.assert_allclose(abstract_scan(scans, *geometry, max_range=5.0, lidar_x_offset=1e-9),
                               abstract_scan(scans, *geometry, max_range=5.0), atol=1e-6)
    with pytest.raises(ScanError, match="lidar_x_offset"):
        abstract_scan(scans[0], *geometry, lidar_x_offset=math.nan)


# --- every scan of three real lidars ----------------------------------------------------------------

def reference_abstraction(ranges, angle_min, angle_increment, range_min, range_max, max_range, sectors=36):
    """Brute force, beam by beam, straight from the documented rules (no shared code with the module)."""
    width = 2 * math.pi / sectors
    best: list[float | None] = [None] * sectors
    covered = [False] * sectors
    for i, r in enumerate(ranges):
        position = math.fmod(angle_min + i * angle_increment + math.pi, 2 * math.pi) / width
        position += sectors if position < 0 else 0
        if abs(position - round(position)) < 1e-6:  # on a boundary: the sector starting there
            position = round(position)
        k = int(position) % sectors
        covered[k] = True
        r = float(r)
        if r == math.inf or (math.isfinite(r) and r > range_max):
            value = max_range
        elif r == -math.inf:
            value = range_min
        elif math.isnan(r) or r < range_min or r == 0.0:
            continue
        else:
            value = min(r, max_range)
        best[k] = value if best[k] is None else min(best[k], value)
    invalid, uncovered = min(range_min, max_range), max_range
    return np.array([
        (invalid if b is None else b) if c else uncovered for b, c in zip(best, covered, strict=True)
    ])


REAL_SCANS = [
    ("neato-lds-teleop/test-bag", 361),  # rosbag2 sqlite3, +inf for no return, angle_min -pi
    ("neato-lds-teleop/derived-rosbag2-mcap/test-bag_mcap", 361),
    ("barc-rplidar/intersection.bag", 360),  # ROS 1, 359 deg
    ("barc-rplidar/derived-rosbag2-mcap/intersection_mcap", 360),
    ("hokuyo-urg/laser_scan_matcher_demo.repaired.bag", 681),  # ROS 1 (2010), 239 deg, 0.0 invalid
    ("hokuyo-urg/derived-rosbag2-mcap/laser_scan_matcher_demo_mcap", 681),
    ("hokuyo-urg/derived-rosbag2-mcap/laser_scan_splitter_demo_mcap", 512),  # 180 deg
]


def read_laser_scans(path: Path) -> list:
    """Every LaserScan in a bag (rosbag2 sqlite3/MCAP or ROS 1) via rosbags.

    The 2010 Hokuyo bag's embedded definitions lack std_msgs/Header, so ROS 1 bags are decoded with the
    Noetic type store rather than the bag's own definitions.
    """
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag1 import Reader as Ros1Reader
    from rosbags.typesys import Stores, get_typestore

    if path.suffix == ".bag":
        store = get_typestore(Stores.ROS1_NOETIC)
        with Ros1Reader(path) as reader:
            conns = [c for c in reader.connections if c.msgtype == "sensor_msgs/msg/LaserScan"]
            return [store.deserialize_ros1(raw, c.msgtype) for c, _, raw in reader.messages(connections=conns)]
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if c.topic == "/scan"]
        return [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=conns)]


@pytest.mark.parametrize(("relative", "beams"), REAL_SCANS, ids=[p for p, _ in REAL_SCANS])
def test_real_recordings_abstract_like_the_reference(shared_data: Path, relative: str, beams: int) -> None:
    scans = read_laser_scans(shared_data / "real-bags" / relative)
    assert len(scans) > 50
    for scan in scans:
        assert len(scan.ranges) == beams
        args = (scan.ranges, scan.angle_min, scan.angle_increment, scan.range_min, scan.range_max)
        out = abstract_scan(*args, max_range=5.0)
        assert np.all(np.isfinite(out)) and np.all((out >= 0.0) & (out <= 5.0))
        np.testing.assert_allclose(out, reference_abstraction(*args, max_range=5.0), rtol=0, atol=1e-6)
