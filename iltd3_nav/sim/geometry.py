"""Exact 2D geometry, vectorised over envs: ray casting against segments and discs, and clearances.

Ray casting does not test every beam against every primitive (envs x beams x primitives is far too much work
at 1800 beams). For each (env, primitive) pair it computes the exact angular span the primitive subtends from
the lidar; every beam inside that span hits it, at a distance given in closed form (polar line equation
t = p / cos(theta - phi) for segments, t = c cos(d) - sqrt(r^2 - c^2 sin^2(d)) for discs). Work is then
proportional to the beams that actually hit something, and the nearest hit per beam wins.

Lidar convention: a 360 deg scan with ``beams[e]`` beams starting straight behind the robot, beam i at bearing
``-pi + i * 2pi / beams[e]`` in the robot frame (the order perception expects, counter-clockwise).
"""

from __future__ import annotations

import math

import numpy as np

from iltd3_nav.perception import wrap_angle

TWO_PI = 2.0 * math.pi
_EPS = 1e-12
_SPAN_EPS = 1e-9
"""Beams within this fraction of a beam spacing of a span's edge count as inside (tangent and endpoint hits)."""


def to_robot_frame(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World points (E, ..., 2) in the frame of each env's pose (E, 3): x ahead, y to the left."""
    shape = (len(pose),) + (1,) * (points.ndim - 2)
    dx, dy = points[..., 0] - pose[:, 0].reshape(shape), points[..., 1] - pose[:, 1].reshape(shape)
    c, s = np.cos(pose[:, 2]).reshape(shape), np.sin(pose[:, 2]).reshape(shape)
    return np.stack([c * dx + s * dy, -s * dx + c * dy], axis=-1)


def point_segment_distance(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distance from points (..., 2) to segments as (..., S).

    ``segments`` is (S, 4) shared by all points, or (E, S, 4) per leading index of ``points`` (E, ..., 2).
    Written per coordinate: numpy reductions over a length-2 axis are several times slower.
    """
    p = np.asarray(points, dtype=np.float64)
    seg = np.asarray(segments, dtype=np.float64)
    if seg.ndim == 3:
        seg = seg.reshape(seg.shape[0], *([1] * (p.ndim - 2)), *seg.shape[1:])
    px, py = p[..., 0, None], p[..., 1, None]
    ax, ay = seg[..., 0], seg[..., 1]
    abx, aby = seg[..., 2] - ax, seg[..., 3] - ay
    length2 = np.maximum(abx * abx + aby * aby, _EPS)
    dx, dy = px - ax, py - ay
    t = np.clip((dx * abx + dy * aby) / length2, 0.0, 1.0)
    dx -= t * abx
    dy -= t * aby
    return np.sqrt(dx * dx + dy * dy)


def point_circle_distance(points: np.ndarray, circles: np.ndarray) -> np.ndarray:
    """Signed distance from points (..., 2) to circles (..., C, 3) (negative inside) as (..., C).

    ``circles`` broadcasts against the points' batch shape, so per-env moving discs work too.
    """
    p = np.asarray(points, dtype=np.float64)[..., None, :]
    return np.linalg.norm(p - circles[..., :2], axis=-1) - circles[..., 2]


def polygon_edges(polygon: np.ndarray) -> np.ndarray:
    """A closed polygon's (N, 2) corners as its N edges (N, 4): x0, y0, x1, y1, the last back to the first."""
    return np.concatenate([polygon, np.roll(polygon, -1, axis=0)], axis=1)


def stack_polygons(polygons: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """All polygons' edges stacked (N, 4) and each polygon's first edge index (for ``points_in_polygons``)."""
    if not polygons:
        return np.zeros((0, 4)), np.zeros(0, dtype=np.int64)
    edges = np.concatenate([polygon_edges(q) for q in polygons])
    return edges, np.cumsum([0] + [len(q) for q in polygons[:-1]])


def points_in_polygons(points: np.ndarray, edges: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Whether each point (..., 2) lies inside any polygon (crossing-number test over all edges at once)."""
    p = np.asarray(points, dtype=np.float64)
    if not len(edges):
        return np.zeros(p.shape[:-1], dtype=bool)
    x, y = p[..., 0, None], p[..., 1, None]
    x1, y1, x2, y2 = edges.T
    straddles = (y1 > y) != (y2 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
    crossings = np.add.reduceat((straddles & (x < x_cross)).astype(np.int64), starts, axis=-1)
    return np.any(crossings % 2 == 1, axis=-1)


def _expand_spans(start_index: np.ndarray, counts: np.ndarray, beams: np.ndarray):
    """Flatten per-item beam spans into one beam index per (item, beam) pair; indices wrap around the scan.

    Returns the counts (negative ones clipped to 0: ``np.repeat(x, counts)`` spreads per-item values over
    the pairs, cheaper than gathering), the beam indices, and each pair's beam count (a scalar when all
    items share one, which spares the large repeats). ``start_index`` lies in [0, beams] and
    counts <= beams, so one conditional subtraction wraps.
    """
    counts = np.maximum(counts, 0)
    beam = np.arange(counts.sum())
    beam += np.repeat(start_index - (np.cumsum(counts) - counts), counts)
    n = beams[0] if beams.size and np.all(beams == beams[0]) else np.repeat(beams, counts)
    np.subtract(beam, n, out=beam, where=beam >= n)
    return counts, beam, n


def _spans(start_angle: np.ndarray, width: np.ndarray, yaw: np.ndarray, beams: np.ndarray):
    """First beam index and beam count whose bearing lies in [start, start + width] (world angles)."""
    increment = TWO_PI / beams
    rel = np.mod(start_angle - (yaw - math.pi), TWO_PI) / increment
    first = np.ceil(rel - _SPAN_EPS).astype(np.int64)
    last = np.floor(rel + width / increment + _SPAN_EPS).astype(np.int64)
    return first, np.minimum(last - first + 1, beams)


def cast_rays(
    origins: np.ndarray,
    yaws: np.ndarray,
    beams: np.ndarray,
    segments: np.ndarray,
    circles: np.ndarray,
    max_distance: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact first-hit distance of every beam of every env's 360 deg lidar.

    origins (E, 2), yaws (E,), beams (E,) int beam counts, segments (S, 4) shared by all envs, circles
    (E, C, 3) per env (static discs repeated plus moving ones). Returns ``(distances, offsets)``: a flat
    float64 array holding env e's beams at ``distances[offsets[e]:offsets[e + 1]]``, ``inf`` where nothing lies
    within ``max_distance``, and 0.0 for all beams of an env whose lidar is inside a disc.
    """
    origins = np.asarray(origins, dtype=np.float64)
    yaws = np.asarray(yaws, dtype=np.float64)
    beams = np.asarray(beams, dtype=np.int64)
    n_env = origins.shape[0]
    offsets = np.concatenate([[0], np.cumsum(beams)])
    out = np.full(int(offsets[-1]), np.inf)

    if len(segments):
        near = point_segment_distance(origins, segments) <= max_distance  # (E, S)
        env, seg = np.nonzero(near)
        a = segments[seg, :2] - origins[env]  # endpoints relative to the lidar, per (env, segment) item
        b = segments[seg, 2:] - origins[env]
        angle_a, angle_b = np.arctan2(a[:, 1], a[:, 0]), np.arctan2(b[:, 1], b[:, 0])
        sweep = wrap_angle(angle_b - angle_a)
        first, counts = _spans(np.where(sweep >= 0.0, angle_a, angle_b), np.abs(sweep), yaws[env], beams[env])
        # polar form of the segment's line: a beam at bearing theta inside the span meets it at
        # t = p / cos(theta - phi), p the line's distance from the lidar and phi the bearing of its foot point
        ab = b - a
        normal = np.stack([ab[:, 1], -ab[:, 0]], axis=1) / np.maximum(np.hypot(ab[:, 0], ab[:, 1]), _EPS)[:, None]
        p = np.sum(a * normal, axis=1)
        normal[p < 0] *= -1.0
        counts[np.abs(p) <= _EPS] = 0  # the lidar on the line itself: it sees the segment edge-on
        counts, beam, n = _expand_spans(first, counts, beams[env])
        # pair arrays are large: computed in place, each op in the same order as t = |p| / cos(start + i inc)
        bearing = beam * (TWO_PI / n)
        bearing += np.repeat(yaws[env] - math.pi - np.arctan2(normal[:, 1], normal[:, 0]), counts)  # rel. to phi
        np.cos(bearing, out=bearing)
        np.maximum(bearing, _EPS, out=bearing)
        hit = np.repeat(np.abs(p), counts)
        hit /= bearing
        np.minimum.at(out, np.repeat(offsets[env], counts) + beam, hit)  # nearest hit per beam wins

    inside = np.zeros(n_env, dtype=bool)
    if circles.shape[-2]:
        rel = circles[..., :2] - origins[:, None, :]  # (E, C, 2)
        dist = np.hypot(rel[..., 0], rel[..., 1])
        radius = circles[..., 2]
        inside = np.any(dist <= radius, axis=-1)
        near = (dist > radius) & (dist - radius <= max_distance)
        env = np.nonzero(near)[0]
        c, r = dist[near], radius[near]
        half = np.arcsin(np.clip(r / c, 0.0, 1.0))
        centre = np.arctan2(rel[..., 1], rel[..., 0])[near]
        first, counts = _spans(centre - half, 2.0 * half, yaws[env], beams[env])
        counts, beam, n = _expand_spans(first, counts, beams[env])
        # in place, same op order as t = c cos(d) - sqrt(max(r^2 - (c sin(d))^2, 0))
        delta = beam * (TWO_PI / n)
        delta += np.repeat(yaws[env] - math.pi - centre, counts)
        cc = np.repeat(c, counts)
        across = np.sin(delta)
        across *= cc
        across *= across
        root = np.repeat(r, counts)
        root *= root
        root -= across
        np.maximum(root, 0.0, out=root)
        np.sqrt(root, out=root)
        hit = np.cos(delta, out=delta)
        hit *= cc
        hit -= root
        np.minimum.at(out, np.repeat(offsets[env], counts) + beam, hit)

    out[out > max_distance] = np.inf
    for e in np.flatnonzero(inside):
        out[offsets[e]:offsets[e + 1]] = 0.0
    return out, offsets
