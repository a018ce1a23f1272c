"""The peer pipeline, built from public libraries, run in its own interpreter (.venv-peers).

extremitypathfinder (2.7 pins numpy<2) computes the obstacle-aware distances among the stops;
the ordering is exact (brute force over precedence-respecting permutations, as in
bench_common.exact_order) for the paper's sizes, or OR-Tools for large missions.

Reads JSON on stdin: {"missions": [{"key", "points": [[x, y], ...] (start, stops..., home),
"keepouts": [[[x, y], ...], ...] (original polygons), "radius": inflation radius,
"quad_segs": arc segments per quarter circle, "before": [[p, v], ...] (indices into points),
"return_home": bool, "large": bool, "repeats": int}]}
Writes JSON on stdout: {"versions": {...}, "results": [{"key", "dist_ms", "order_ms",
"total_ms", "length", "distance": matrix, "unreachable_pairs": int} | {"key", "error"}]}
The timed part is exactly what a user of these libraries would run per mission: inflate and store
the polygons, prepare the visibility graph, query all stop pairs, order the stops.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np
import shapely
from bench_common import exact_order, ortools_order


def environment(keepouts: list, radius: float, quad_segs: int, points: np.ndarray):
    from extremitypathfinder import PolygonEnvironment

    polys = [shapely.Polygon(k) for k in keepouts]
    holes = []
    if polys:
        inflated = shapely.union_all(shapely.buffer(polys, radius, quad_segs=quad_segs))
        parts = inflated.geoms if isinstance(inflated, shapely.MultiPolygon) else [inflated]
        for part in parts:
            ring = shapely.LinearRing(part.exterior.coords)
            if ring.is_ccw:  # holes clockwise
                ring = shapely.LinearRing(list(ring.coords)[::-1])
            holes.append([tuple(c) for c in list(ring.coords)[:-1]])
        all_xy = np.concatenate([np.asarray(points), *[np.asarray(h) for h in holes]])
    else:
        all_xy = np.asarray(points)
    lo = all_xy.min(axis=0) - 100.0
    hi = all_xy.max(axis=0) + 100.0
    boundary = [(lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1])]  # counter-clockwise
    env = PolygonEnvironment()
    env.store(boundary, holes, validate=False)  # store() also prepares the visibility graph
    return env


def distances(env, points: np.ndarray) -> tuple[np.ndarray, int]:
    s = len(points)
    dist = np.zeros((s, s))
    missing = 0
    for i in range(s):
        for j in range(i + 1, s):
            _, length = env.find_shortest_path(tuple(points[i]), tuple(points[j]), verify=False)
            if length is None:
                length = float("inf")
                missing += 1
            dist[i, j] = dist[j, i] = length
    return dist, missing


def run_one(m: dict) -> dict:
    points = np.asarray(m["points"], dtype=float)
    s = len(points)
    start, end = 0, s - 1
    visits = list(range(1, s - 1))
    before: dict[int, set[int]] = {v: set() for v in visits}
    for p, v in m["before"]:
        before[v].add(p)
    runs = []
    for _ in range(max(1, int(m.get("repeats", 1)))):
        t0 = time.perf_counter()
        env = environment(m["keepouts"], m["radius"], m["quad_segs"], points)
        dist, missing = distances(env, points)
        t1 = time.perf_counter()
        if m["large"]:
            order, length = ortools_order(dist, start, visits, end, guided=False)
        else:
            result = exact_order(dist, start, visits, end if m["return_home"] else None, before)
            if result is None:
                return {"key": m["key"], "error": "exact ordering exceeded its node budget"}
            order, length, _ = result
        t2 = time.perf_counter()
        runs.append(((t1 - t0) * 1e3, (t2 - t1) * 1e3, (t2 - t0) * 1e3))
    return {"key": m["key"], "dist_ms": statistics.median(r[0] for r in runs),
            "order_ms": statistics.median(r[1] for r in runs), "total_ms": statistics.median(r[2] for r in runs),
            "length": length, "order": order,
            "distance": [[x if np.isfinite(x) else None for x in row] for row in dist],
            "unreachable_pairs": missing}


def versions() -> dict:
    from importlib.metadata import version

    out = {"python": sys.version.split()[0]}
    for pkg in ("extremitypathfinder", "numpy", "shapely", "ortools", "networkx"):
        try:
            out[pkg] = version(pkg)
        except Exception:
            out[pkg] = "missing"
    from extremitypathfinder import utils_numba

    out["numba"] = version("numba") if getattr(utils_numba, "using_numba", True) else "not used (pure-Python fallback)"
    return out


def warm_up() -> None:
    """One untimed query, so that numba's JIT compilation (if numba is installed) is not timed."""
    env = environment([[(10, 10), (20, 10), (20, 20), (10, 20)]], 1.0, 2, np.array([[0.0, 0.0], [30.0, 30.0]]))
    env.find_shortest_path((0.0, 0.0), (30.0, 30.0), verify=False)
    env.find_shortest_path((0.0, 30.0), (30.0, 0.0), verify=False)


def main() -> int:
    request = json.load(sys.stdin)
    warm_up()
    results = []
    for m in request["missions"]:
        try:
            results.append(run_one(m))
        except Exception as exc:
            results.append({"key": m["key"], "error": f"{type(exc).__name__}: {exc}"})
    json.dump({"versions": versions(), "results": results}, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
