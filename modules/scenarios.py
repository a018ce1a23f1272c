"""Seeded random missions of the paper's scenario kinds (Table 1), and large ones.

Used by the benchmark, the property-based tests and the evaluation, so that all three speak of
the same missions. Deterministic: the same kind and seed always give the same mission.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from umca.modules.mission import Finish, GeoPoint, MissionSpec, NoFlyZone, Obstacle, Target, Waypoint

DEFAULT_ORIGIN = GeoPoint(47.397742, 8.545594, 488.0)  # PX4 SITL's default home
TASKS = ("photo", "video", "inspect", "drop")


@dataclass(frozen=True, slots=True)
class ScenarioKind:
    name: str
    waypoints: tuple[int, int]
    obstacles: tuple[int, int]
    targets: tuple[int, int]
    zones: tuple[int, int] = (0, 0)
    area_m: float = 600.0


# Paper Table 1; "large" is ours: 100 stops among 50 obstacles.
BASIC = ScenarioKind("basic", (3, 5), (0, 0), (2, 4))
COMPLEX = ScenarioKind("complex", (5, 8), (3, 7), (3, 5))
DYNAMIC = ScenarioKind("dynamic", (5, 8), (2, 5), (3, 5))
LARGE = ScenarioKind("large", (0, 0), (50, 50), (100, 100), area_m=2500.0)
KINDS = {k.name: k for k in (BASIC, COMPLEX, DYNAMIC, LARGE)}


def random_mission(kind: ScenarioKind, seed: int, *, constraints: bool = True,
                   finish: Finish = Finish.RETURN_HOME, obstacles: int | None = None,
                   waypoints: int | None = None, targets: int | None = None) -> MissionSpec:
    """A feasible-by-construction mission: stops keep clear of every inflated obstacle."""
    rng = np.random.default_rng(seed)
    margin = 5.0
    n_obs = obstacles if obstacles is not None else int(rng.integers(kind.obstacles[0], kind.obstacles[1] + 1))
    n_wp = waypoints if waypoints is not None else int(rng.integers(kind.waypoints[0], kind.waypoints[1] + 1))
    n_tg = targets if targets is not None else int(rng.integers(kind.targets[0], kind.targets[1] + 1))
    size = kind.area_m
    shapes: list[shapely.Polygon] = []
    obs: list[Obstacle] = []
    attempts = 0
    while len(obs) < n_obs and attempts < 5000:
        attempts += 1
        cx, cy = rng.uniform(-0.1 * size, size, 2)
        w, h = rng.uniform(0.03 * size, 0.09 * size, 2) if kind.name != "large" else rng.uniform(20, 70, 2)
        angle = rng.uniform(0, np.pi / 2)
        corners = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2
        rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        pts = corners @ rot.T + [cx, cy]
        poly = shapely.Polygon(pts)
        if poly.distance(shapely.Point(0, 0)) < 3 * margin + 5:
            continue
        if any(poly.distance(s) < 2.5 * margin for s in shapes):
            continue
        shapes.append(poly)
        tall = bool(rng.random() < 0.8)
        obs.append(Obstacle(f"O{len(obs) + 1}", tuple((float(x), float(y)) for x, y in pts),
                            None if tall and rng.random() < 0.5 else (60.0 if tall else 10.0)))
    blocked = shapely.union_all([s.buffer(margin + 3) for s in shapes]) if shapes else shapely.Polygon()

    def free_point() -> tuple[float, float]:
        while True:
            p = rng.uniform(-0.1 * size, size, 2)
            if not blocked.contains(shapely.Point(p)) and np.hypot(*p) > 10:
                return (round(float(p[0]), 2), round(float(p[1]), 2))

    wps = tuple(Waypoint(f"W{i + 1}", free_point()) for i in range(n_wp))
    tgs = []
    for i in range(n_tg):
        task = TASKS[int(rng.integers(0, len(TASKS)))]
        duration = float(rng.integers(3, 15)) if task in ("video", "inspect") else 0.0
        priority = int(rng.integers(0, 3)) if constraints and rng.random() < 0.4 else 0
        after: tuple[str, ...] = ()
        if constraints and wps and rng.random() < 0.3:
            after = (wps[int(rng.integers(0, len(wps)))].id,)
        tgs.append(Target(f"T{i + 1}", free_point(), task, duration, priority, after))
    return MissionSpec(origin=DEFAULT_ORIGIN, name=f"{kind.name}-{seed}", cruise_altitude_m=30.0,
                       cruise_speed_m_s=8.0, safety_margin_m=margin, waypoints=wps, targets=tuple(tgs),
                       obstacles=tuple(obs), no_fly_zones=(), finish=finish)


def zone_across(spec: MissionSpec, a: tuple[float, float], b: tuple[float, float], zone_id: str,
                half_width_m: float = 20.0, half_length_m: float = 15.0) -> NoFlyZone:
    """A rectangular no-fly zone straddling the segment a-b at its middle (blocks that leg)."""
    mid = np.add(a, b) / 2
    d = np.subtract(b, a)
    d = d / (np.hypot(*d) or 1.0)
    n = np.array([-d[1], d[0]])
    pts = [mid + d * sx * half_length_m + n * sy * half_width_m for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    return NoFlyZone(zone_id, tuple((float(p[0]), float(p[1])) for p in pts))
