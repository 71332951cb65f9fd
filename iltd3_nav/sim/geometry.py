"""Exact 2D geometry, vectorised over envs: ray casting against segments and discs, and clearances.

Ray casting does not test every beam against every primitive (envs x beams x primitives is far too much work
at 1800 beams). For each (env, primitive) pair it computes the angular span the primitive subtends from the
lidar, widened by one beam on each side, and tests only the beams inside it with the exact ray-segment or
ray-circle formula. Work is then proportional to the beams that can actually hit something. The span is only a
culling step: every reported distance comes from the exact intersection.

Lidar convention: a 360 deg scan with ``beams[e]`` beams starting straight behind the robot, beam i at bearing
``-pi + i * 2pi / beams[e]`` in the robot frame (the order perception expects, counter-clockwise).
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi
_EPS = 1e-12


def point_segment_distance(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distance from points (..., 2) to segments as (..., S).

    ``segments`` is (S, 4) shared by all points, or (E, S, 4) per leading index of ``points`` (E, ..., 2).
    """
    p = np.asarray(points, dtype=np.float64)
    seg = np.asarray(segments, dtype=np.float64)
    if seg.ndim == 3:
        seg = seg.reshape(seg.shape[0], *([1] * (p.ndim - 2)), *seg.shape[1:])
    p = p[..., None, :]
    a, ab = seg[..., :2], seg[..., 2:] - seg[..., :2]
    length2 = np.maximum(np.sum(ab * ab, axis=-1), _EPS)
    t = np.clip(np.sum((p - a) * ab, axis=-1) / length2, 0.0, 1.0)
    d = p - a - t[..., None] * ab
    return np.sqrt(np.sum(d * d, axis=-1))


def point_circle_distance(points: np.ndarray, circles: np.ndarray) -> np.ndarray:
    """Signed distance from points (..., 2) to circles (..., C, 3) (negative inside) as (..., C).

    ``circles`` broadcasts against the points' batch shape, so per-env moving discs work too.
    """
    p = np.asarray(points, dtype=np.float64)[..., None, :]
    return np.linalg.norm(p - circles[..., :2], axis=-1) - circles[..., 2]


def points_in_polygons(points: np.ndarray, polygons: list[np.ndarray]) -> np.ndarray:
    """Whether each point (..., 2) lies inside any of the polygons (crossing-number test)."""
    p = np.asarray(points, dtype=np.float64)
    inside = np.zeros(p.shape[:-1], dtype=bool)
    x, y = p[..., 0, None], p[..., 1, None]
    for poly in polygons:
        x1, y1 = poly[:, 0], poly[:, 1]
        x2, y2 = np.roll(x1, -1), np.roll(y1, -1)
        straddles = (y1 > y) != (y2 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
        crossings = np.sum(straddles & (x < x_cross), axis=-1)
        inside |= crossings % 2 == 1
    return inside


def _expand_spans(start_index: np.ndarray, counts: np.ndarray, beams: np.ndarray):
    """Flatten per-item beam spans into (item, beam) pairs; beam indices wrap around the scan."""
    counts = np.maximum(counts, 0)
    total = int(counts.sum())
    item = np.repeat(np.arange(counts.size), counts)
    first = np.cumsum(counts) - counts
    beam = (start_index[item] + np.arange(total) - first[item]) % beams[item]
    return item, beam


def _spans(start_angle: np.ndarray, width: np.ndarray, yaw: np.ndarray, beams: np.ndarray):
    """First beam index and beam count covering [start, start + width] (world angles) with a one-beam margin."""
    increment = TWO_PI / beams
    rel = np.mod(start_angle - (yaw - math.pi), TWO_PI) / increment
    first = np.ceil(rel - 1.0).astype(np.int64)
    last = np.floor(rel + width / increment + 1.0).astype(np.int64)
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
    indices, hits = [], []

    if len(segments):
        a = segments[None, :, :2] - origins[:, None, :]  # (E, S, 2) endpoints relative to the lidar
        b = segments[None, :, 2:] - origins[:, None, :]
        angle_a = np.arctan2(a[..., 1], a[..., 0])
        angle_b = np.arctan2(b[..., 1], b[..., 0])
        sweep = np.mod(angle_b - angle_a + math.pi, TWO_PI) - math.pi
        start = np.where(sweep >= 0.0, angle_a, angle_b)
        near = point_segment_distance(origins, segments) <= max_distance
        env = np.broadcast_to(np.arange(n_env)[:, None], near.shape)[near]
        seg = np.broadcast_to(np.arange(len(segments))[None, :], near.shape)[near]
        first, counts = _spans(start[near], np.abs(sweep[near]), yaws[env], beams[env])
        item, beam = _expand_spans(first, counts, beams[env])
        e, s = env[item], seg[item]
        theta = yaws[e] - math.pi + beam * (TWO_PI / beams[e])
        dx, dy = np.cos(theta), np.sin(theta)
        q = segments[s, :2] - origins[e]
        sx, sy = segments[s, 2] - segments[s, 0], segments[s, 3] - segments[s, 1]
        denom = dx * sy - dy * sx
        safe = np.where(np.abs(denom) > _EPS, denom, 1.0)
        t = (q[:, 0] * sy - q[:, 1] * sx) / safe
        u = (q[:, 0] * dy - q[:, 1] * dx) / safe
        ok = (np.abs(denom) > _EPS) & (t >= 0.0) & (u >= 0.0) & (u <= 1.0)
        indices.append(offsets[e[ok]] + beam[ok])
        hits.append(t[ok])

    inside = np.zeros(n_env, dtype=bool)
    if circles.shape[-2]:
        rel = circles[..., :2] - origins[:, None, :]  # (E, C, 2)
        dist = np.hypot(rel[..., 0], rel[..., 1])
        radius = circles[..., 2]
        inside = np.any(dist <= radius, axis=-1)
        near = (dist > radius) & (dist - radius <= max_distance)
        env, disc = np.nonzero(near)
        half = np.arcsin(np.clip(radius[near] / dist[near], 0.0, 1.0))
        centre = np.arctan2(rel[..., 1], rel[..., 0])[near]
        first, counts = _spans(centre - half, 2.0 * half, yaws[env], beams[env])
        item, beam = _expand_spans(first, counts, beams[env])
        e, c = env[item], disc[item]
        theta = yaws[e] - math.pi + beam * (TWO_PI / beams[e])
        q = rel[e, c]
        along = q[:, 0] * np.cos(theta) + q[:, 1] * np.sin(theta)
        miss2 = np.einsum("nk,nk->n", q, q) - along**2
        r2 = circles[e, c, 2] ** 2
        ok = (miss2 <= r2) & (along > 0.0)
        indices.append(offsets[e[ok]] + beam[ok])
        hits.append(along[ok] - np.sqrt(np.maximum(r2[ok] - miss2[ok], 0.0)))

    if indices:
        np.minimum.at(out, np.concatenate(indices), np.concatenate(hits))
    out[out > max_distance] = np.inf
    for e in np.flatnonzero(inside):
        out[offsets[e]:offsets[e + 1]] = 0.0
    return out, offsets
