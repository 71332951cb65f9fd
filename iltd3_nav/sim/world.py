"""Worlds: static geometry, moving obstacles and fixed runs, loaded from YAML data files (never Python code).

A world file (see ``worlds/*.yaml``; users author their own and pass its path) holds:

- ``bounds: [x_min, y_min, x_max, y_max]`` - the outer walls (m).
- ``walls`` (thin segments ``[x1, y1, x2, y2]``), ``boxes`` (``[cx, cy, width, height, yaw_deg]``),
  ``circles`` (``[cx, cy, r]``) and ``polygons`` (vertex lists) - the static map.
- ``moving``: discs ``{radius, speed, waypoints: [[x, y], ...], phase}`` following a closed loop (``phase`` in
  [0, 1) is where on the loop it starts) or ``{radius, speed, area: [x_min, y_min, x_max, y_max]}`` doing a
  bounded random walk (the disc stays inside ``area``, which must be wider and taller than it). Speeds in m/s.
- ``runs``: fixed episodes ``{start: [x, y, yaw], goal: [x, y], t0}`` (``t0`` s: how far the waypoint loops
  have advanced at the start). Worlds without runs sample free starts and goals (``sampling``).
- ``time_limit`` (s), ``goal_tolerance`` (m), ``sampling: {min_goal_distance, clearance}``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from iltd3_nav.sim.geometry import (
    point_circle_distance,
    point_segment_distance,
    points_in_polygons,
    polygon_edges,
    stack_polygons,
)

WORLDS_DIR = Path(__file__).with_name("worlds")
WORLD_NAMES = ("train-1", "train-2", "train-3", "train-4", "test")


class WorldError(ValueError):
    """A world name or file that cannot be loaded; the message names the file and the problem."""


@dataclass(frozen=True)
class MovingObstacle:
    """A moving disc: follows ``waypoints`` as a closed loop, or random-walks inside ``area``."""

    radius: float
    speed: float
    waypoints: np.ndarray | None = None
    area: tuple[float, float, float, float] | None = None
    phase: float = 0.0


@dataclass(frozen=True)
class Run:
    """One fixed episode: start pose (x, y, yaw), goal (x, y), and the obstacles' time offset ``t0``."""

    start: tuple[float, float, float]
    goal: tuple[float, float]
    t0: float = 0.0


@dataclass(frozen=True)
class World:
    name: str
    bounds: tuple[float, float, float, float]
    segments: np.ndarray  # (S, 4): outer walls, thin walls and polygon edges
    circles: np.ndarray  # (C, 3) static discs
    polygons: tuple[np.ndarray, ...]  # boxes and polygons as vertex arrays (for inside tests and drawing)
    moving: tuple[MovingObstacle, ...] = ()
    runs: tuple[Run, ...] = ()
    time_limit: float = 60.0
    goal_tolerance: float = 0.3
    min_goal_distance: float = 3.0
    clearance: float = 0.45
    source: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_polygon_edges", stack_polygons(list(self.polygons)))

    def static_clearance(self, points: np.ndarray) -> np.ndarray:
        """Distance (m) from points (..., 2) to the nearest static obstacle; negative inside solids."""
        p = np.asarray(points, dtype=np.float64)
        d = point_segment_distance(p, self.segments).min(axis=-1)
        if len(self.circles):
            d = np.minimum(d, point_circle_distance(p, self.circles).min(axis=-1))
        if self.polygons:
            d = np.where(points_in_polygons(p, *self._polygon_edges), -d, d)
        return d

    def sample_free(self, rng: np.random.Generator, n: int, clearance: float) -> np.ndarray:
        """``n`` points at least ``clearance`` from static obstacles (rejection sampling)."""
        x0, y0, x1, y1 = self.bounds
        out = np.empty((0, 2))
        for _ in range(200):
            cand = rng.uniform((x0, y0), (x1, y1), size=(max(4 * n, 64), 2))
            ok = self.static_clearance(cand) >= clearance
            out = np.concatenate([out, cand[ok]])
            if len(out) >= n:
                return out[:n]
        raise WorldError(f"world {self.name!r}: cannot find free points with clearance {clearance} m")

    def sample_episode(self, rng: np.random.Generator) -> Run:
        """A random free start/goal pair at least ``min_goal_distance`` apart, start facing a random way."""
        for _ in range(100):
            start, goal = self.sample_free(rng, 2, self.clearance)
            if np.hypot(*(goal - start)) >= self.min_goal_distance:
                yaw = float(rng.uniform(-math.pi, math.pi))
                return Run((float(start[0]), float(start[1]), yaw), (float(goal[0]), float(goal[1])))
        raise WorldError(f"world {self.name!r}: no start/goal pair {self.min_goal_distance} m apart")


def _box(cx: float, cy: float, w: float, h: float, yaw_deg: float = 0.0) -> np.ndarray:
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    corners = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2.0
    return corners @ np.array([[c, s], [-s, c]]) + (cx, cy)


def _array(data, width: int, what: str, source: str) -> np.ndarray:
    arr = np.asarray(data if data else np.zeros((0, width)), dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != width:
        raise WorldError(f"{source}: '{what}' must be a list of {width}-number lists")
    return arr


def world_from_dict(data: dict, source: str = "<dict>") -> World:
    """Build a World from parsed YAML; raises WorldError naming ``source`` and the bad key."""
    if not isinstance(data, dict) or "bounds" not in data:
        raise WorldError(f"{source}: a world needs at least 'bounds: [x_min, y_min, x_max, y_max]'")
    try:
        x0, y0, x1, y1 = (float(v) for v in data["bounds"])
        outer = np.array([[x0, y0, x1, y0], [x1, y0, x1, y1], [x1, y1, x0, y1], [x0, y1, x0, y0]])
        boxes = _array(data.get("boxes"), 5, "boxes", source)
        polygons = [_box(*b) for b in boxes]
        polygons += [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in data.get("polygons") or []]
        segments = np.concatenate(
            [outer, _array(data.get("walls"), 4, "walls", source)] + [polygon_edges(p) for p in polygons]
        )
        moving = tuple(
            MovingObstacle(
                radius=float(m["radius"]),
                speed=float(m["speed"]),
                waypoints=None if "waypoints" not in m else np.asarray(m["waypoints"], float).reshape(-1, 2),
                area=None if "area" not in m else tuple(float(v) for v in m["area"]),
                phase=float(m.get("phase", 0.0)),
            )
            for m in data.get("moving") or []
        )
        runs = tuple(
            Run(tuple(float(v) for v in r["start"]), tuple(float(v) for v in r["goal"]), float(r.get("t0", 0.0)))
            for r in data.get("runs") or []
        )
        sampling = data.get("sampling") or {}
        world = World(
            name=str(data.get("name", Path(source).stem)),
            bounds=(x0, y0, x1, y1),
            segments=segments,
            circles=_array(data.get("circles"), 3, "circles", source),
            polygons=tuple(polygons),
            moving=moving,
            runs=runs,
            time_limit=float(data.get("time_limit", 60.0)),
            goal_tolerance=float(data.get("goal_tolerance", 0.3)),
            min_goal_distance=float(sampling.get("min_goal_distance", 3.0)),
            clearance=float(sampling.get("clearance", 0.45)),
            source=source,
        )
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, WorldError):
            raise
        raise WorldError(f"{source}: malformed world ({type(exc).__name__}: {exc})") from None
    for m in world.moving:
        if (m.waypoints is None) == (m.area is None) or m.radius <= 0 or m.speed < 0:
            raise WorldError(f"{source}: each moving obstacle needs radius > 0, speed >= 0 and "
                             "exactly one of 'waypoints' or 'area'")
        if m.area is not None and min(m.area[2] - m.area[0], m.area[3] - m.area[1]) <= 2 * m.radius:
            raise WorldError(f"{source}: a random walker's area {list(m.area)} must be wider and taller than "
                             f"its diameter {2 * m.radius:g} m")
    if len(world.runs) and len({len(r.start) for r in world.runs} | {3}) != 1:
        raise WorldError(f"{source}: run starts must be [x, y, yaw]")
    return world


def load_world(name_or_path: str | Path) -> World:
    """A shipped world by name (``WORLD_NAMES``) or a YAML file by path."""
    path = Path(name_or_path)
    if str(name_or_path) in WORLD_NAMES:
        path = WORLDS_DIR / f"{name_or_path}.yaml"
    elif not path.suffix:
        raise WorldError(f"unknown world {name_or_path!r}: use one of {', '.join(WORLD_NAMES)} or a .yaml path")
    if not path.is_file():
        raise WorldError(f"world file {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise WorldError(f"{path}: not valid YAML ({exc})") from None
    return world_from_dict(data, str(path))
