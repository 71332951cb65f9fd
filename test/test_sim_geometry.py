"""Exact ray casting and clearances: known distances, tangents, endpoints, beams starting inside obstacles."""

import math

import numpy as np
import pytest

from iltd3_nav.sim.geometry import (
    cast_rays,
    point_circle_distance,
    point_segment_distance,
    points_in_polygons,
    stack_polygons,
)

NO_CIRCLES = np.zeros((1, 0, 3))


def cast(segments=(), circles=(), beams=4, origin=(0.0, 0.0), yaw=0.0, max_distance=10.0):
    segs = np.asarray(segments, dtype=float).reshape(-1, 4)
    circ = np.asarray(circles, dtype=float).reshape(1, -1, 3)
    d, offsets = cast_rays(np.array([origin]), np.array([yaw]), np.array([beams]), segs, circ, max_distance)
    assert offsets.tolist() == [0, beams]
    return d


def test_beam_order_starts_behind_and_runs_counter_clockwise():
    # beams at -pi, -pi/2, 0, +pi/2: a wall ahead is seen by beam 2 only, one to the left by beam 3 only
    ahead = cast([[2.0, -1.0, 2.0, 1.0]])
    assert ahead[2] == pytest.approx(2.0, abs=1e-12)
    assert np.isinf(ahead[[0, 1, 3]]).all()
    left = cast([[-1.0, 3.0, 1.0, 3.0]])
    assert left[3] == pytest.approx(3.0, abs=1e-12) and np.isinf(left[:3]).all()


def test_yaw_rotates_the_scan():
    d = cast([[2.0, -1.0, 2.0, 1.0]], yaw=math.pi / 2)  # robot faces +y: the wall at x = 2 is now on its right
    assert d[1] == pytest.approx(2.0, abs=1e-12)


def test_ray_through_segment_endpoint_hits():
    d = cast([[2.0, 0.0, 2.0, 1.0]])
    assert d[2] == pytest.approx(2.0, abs=1e-12)


def test_circle_hit_and_tangent_ray():
    assert cast(circles=[[3.0, 0.0, 0.5]])[2] == pytest.approx(2.5, abs=1e-12)
    tangent = cast(circles=[[2.0, 1.0, 1.0]])  # the beam along +x touches the circle at (2, 0)
    assert tangent[2] == pytest.approx(2.0, abs=1e-9)
    assert np.isinf(cast(circles=[[2.0, 1.0 + 1e-6, 1.0]])[2])  # just missing


def test_obstacles_behind_or_out_of_range_are_not_seen():
    assert np.isinf(cast([[-2.0, -1.0, -2.0, 1.0]])[2])
    assert np.isinf(cast([[12.0, -1.0, 12.0, 1.0]], max_distance=10.0)).all()


def test_beam_starting_inside_a_disc_reads_zero_everywhere():
    d = cast([[2.0, -1.0, 2.0, 1.0]], circles=[[0.1, 0.0, 0.5]], beams=8)
    assert (d == 0.0).all()


def test_nearest_of_several_primitives_wins():
    d = cast([[3.0, -1.0, 3.0, 1.0], [2.0, -1.0, 2.0, 1.0]], circles=[[5.0, 0.0, 0.5]])
    assert d[2] == pytest.approx(2.0)


def test_matches_brute_force_on_random_scenes():
    rng = np.random.default_rng(1)
    n_env, beams = 6, 90
    segs = rng.uniform(0, 10, (12, 4))
    circles = np.concatenate([rng.uniform(1, 9, (n_env, 5, 2)), rng.uniform(0.1, 0.6, (n_env, 5, 1))], -1)
    origins, yaws = rng.uniform(0, 10, (n_env, 2)), rng.uniform(-4, 4, n_env)
    counts = np.array([beams, beams // 2, beams, 36, beams, beams])
    d, offsets = cast_rays(origins, yaws, counts, segs, circles, 10.0)
    for e in range(n_env):
        theta = yaws[e] - math.pi + np.arange(counts[e]) * 2 * math.pi / counts[e]
        dx, dy = np.cos(theta), np.sin(theta)
        best = np.full(counts[e], np.inf)
        for s in segs:
            q, sx, sy = s[:2] - origins[e], s[2] - s[0], s[3] - s[1]
            den = dx * sy - dy * sx
            t, u = (q[0] * sy - q[1] * sx) / den, (q[0] * dy - q[1] * dx) / den
            best = np.where((t >= 0) & (u >= 0) & (u <= 1), np.minimum(best, t), best)
        for cx, cy, r in circles[e]:
            q = np.array([cx, cy]) - origins[e]
            along = q[0] * dx + q[1] * dy
            miss2 = q @ q - along**2
            hit = (miss2 <= r * r) & (along > 0)
            best = np.where(hit, np.minimum(best, along - np.sqrt(np.maximum(r * r - miss2, 0))), best)
        if np.any(np.hypot(*(circles[e, :, :2] - origins[e]).T) <= circles[e, :, 2]):
            best[:] = 0.0
        best[best > 10.0] = np.inf
        np.testing.assert_allclose(d[offsets[e]:offsets[e + 1]], best, atol=1e-9)


def test_point_distances():
    seg = np.array([[0.0, 0.0, 2.0, 0.0]])
    np.testing.assert_allclose(point_segment_distance(np.array([[1.0, 1.0], [3.0, 0.0], [-1.0, -1.0]]), seg)[:, 0],
                               [1.0, 1.0, math.sqrt(2)])
    per_env = np.array([[[0.0, 0.0, 0.0, 1.0]], [[5.0, 0.0, 5.0, 1.0]]])  # one segment per env
    np.testing.assert_allclose(point_segment_distance(np.array([[1.0, 0.5], [1.0, 0.5]]), per_env)[:, 0], [1.0, 4.0])
    circles = np.array([[0.0, 0.0, 1.0]])
    np.testing.assert_allclose(point_circle_distance(np.array([[3.0, 0.0], [0.5, 0.0]]), circles)[:, 0], [2.0, -0.5])
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    triangle = np.array([[3.0, 0.0], [5.0, 0.0], [4.0, 2.0]])
    points = np.array([[0.5, 0.5], [1.5, 0.5], [4.0, 0.5], [4.0, 1.9], [3.1, 1.5]])
    assert points_in_polygons(points, *stack_polygons([square, triangle])).tolist() == [True, False, True, True,
                                                                                          False]


def test_range_limit_is_inclusive_and_applies_to_each_hit():
    wall = [[2.0, -10.0, 2.0, 10.0]]
    assert cast(wall, max_distance=2.0)[2] == pytest.approx(2.0)  # exactly at max_distance: seen
    d = cast(wall, beams=12, max_distance=3.0)  # the beam at 60 deg meets the wall at 4 m > 3 m
    assert d[6] == pytest.approx(2.0) and np.isinf(d[[4, 8]]).all()
    assert cast([[9.8, -1.0, 9.8, 1.0]])[2] == pytest.approx(9.8)  # a segment just within range
    assert cast(circles=[[10.3, 0.0, 0.5]])[2] == pytest.approx(9.8)  # centre beyond, surface within range


def test_span_edges_hit_on_both_sides():
    assert cast([[2.0, -1.0, 2.0, 0.0]])[2] == pytest.approx(2.0, abs=1e-12)  # endpoint at the span's end
    assert cast([[2.0, 0.0, 2.0, -1.0]])[2] == pytest.approx(2.0, abs=1e-12)
    assert cast(circles=[[2.0, -1.0, 1.0]])[2] == pytest.approx(2.0, abs=1e-9)  # tangent from the other side


def test_a_segment_seen_edge_on_and_a_lidar_on_a_rim():
    d = cast([[1.0, 0.0, 3.0, 0.0]], beams=8)  # the lidar on the segment's line
    assert np.all(d[np.isfinite(d)] >= 1.0)
    assert (cast(circles=[[0.5, 0.0, 0.5]], beams=8) == 0.0).all()  # on the rim counts as inside


def test_no_beam_reads_nearer_than_the_nearest_obstacle():
    rng = np.random.default_rng(3)
    segs = rng.uniform(0, 10, (10, 4))
    segs[:3, 1] = segs[:3, 3] = 5.0  # some segments along the lidars' rows
    origins = np.stack([rng.uniform(0, 10, 5), np.full(5, 5.0)], axis=1)
    d, offsets = cast_rays(origins, np.zeros(5), np.full(5, 360), segs, np.zeros((5, 0, 3)), 10.0)
    nearest = point_segment_distance(origins, segs).min(axis=1)
    for e in range(5):
        scan = d[offsets[e]:offsets[e + 1]]
        assert np.all(scan[np.isfinite(scan)] >= nearest[e] - 1e-9)


def test_to_robot_frame():
    from iltd3_nav.sim.geometry import to_robot_frame

    pose = np.array([[1.0, 1.0, math.pi / 2]])
    np.testing.assert_allclose(to_robot_frame(np.array([[[1.0, 3.0], [0.0, 1.0]]]), pose), [[[2.0, 0.0], [0.0, 1.0]]],
                               atol=1e-12)
