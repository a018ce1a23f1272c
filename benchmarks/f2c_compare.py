"""The same survey planned by Fields2Cover (benchmarks/coverage_bench.py), when it is importable.

Fields2Cover (Mier et al., IEEE RA-L 2023; the reference coverage planner of agricultural robotics)
has no wheel on PyPI for this platform: docs/benchmark.md says how it was built here. It plans for
a ground vehicle; the comparison takes what applies to a multirotor: the area with its holes and
the keep-outs' margins cut out (the same geometry ours clips to), swaths of our line spacing, its
boustrophedon decomposition along its own best angle (brute force, fewest swaths), the swaths of
every cell at that cell's best angle, and its route through the cells (``RP_RoutePlannerBase``:
the transits follow the area's borders). Length is the route's (straight swaths and transits, no
Dubins turns: a multirotor turns on the spot); turns are the changes of swath, as ours are counted.

The build here (docs/benchmark.md) had to leave OR-tools out (no C++ headers offline): its
``computeBestRoute`` (the order of the swaths and cells in ``genRoute``) was replaced by a
nearest-neighbour + 2-opt/Or-opt tour, so the route length may be longer than with OR-tools; the
swaths (count, length, decomposition) are Fields2Cover's own and compared as such.
"""

from __future__ import annotations

import math
import time

import shapely

from umca.modules.mission import SurveyArea
from umca.modules.path_planning import Keepout, build_free_space

ARC_SEGMENTS = 16


def _ring(f2c, coords) -> object:  # type: ignore[no-untyped-def]
    pts = [f2c.Point(float(x), float(y)) for x, y in coords]
    if coords[0] != coords[-1]:
        pts.append(f2c.Point(float(coords[0][0]), float(coords[0][1])))
    return f2c.LinearRing(f2c.VectorPoint(pts))


def coverable(area: SurveyArea, zones: list[Keepout], margin_m: float) -> shapely.Geometry:
    """The area minus its holes minus the zones' circumscribed margins (as ours clips)."""
    polygon = shapely.Polygon(area.polygon, [list(h) for h in area.holes])
    space = build_free_space(zones, margin_m)
    grow = space.clearance_m / math.cos(math.pi / (4 * ARC_SEGMENTS)) + 1e-6
    margins = shapely.union_all([shapely.Polygon(z.polygon).buffer(grow, quad_segs=ARC_SEGMENTS) for z in zones])
    return polygon.difference(margins)


def plan_with_fields2cover(area: SurveyArea, zones: list[Keepout], margin_m: float, spacing_m: float) -> dict:
    import fields2cover as f2c

    region = coverable(area, zones, margin_m)
    t0 = time.perf_counter()
    cells = f2c.Cells()
    for part in shapely.get_parts(region):
        cell = f2c.Cell(_ring(f2c, list(part.exterior.coords)))
        for hole in part.interiors:
            cell.addRing(_ring(f2c, list(hole.coords)))
        cells.addGeometry(cell)
    robot = f2c.Robot(spacing_m, spacing_m)
    objective = f2c.OBJ_NSwathModified()  # the same swaths as OBJ_NSwath, ~30x faster
    brute = f2c.SG_BruteForce()
    angle = brute.computeBestAngle(objective, robot.getCovWidth(), cells.getGeometry(0))
    decomposition = f2c.DECOMP_Boustrophedon()
    decomposition.setSplitAngle(angle)
    parts = decomposition.decompose(cells)
    swaths = brute.generateBestSwaths(objective, robot.getCovWidth(), parts)
    route = f2c.RP_RoutePlannerBase().genRoute(cells, swaths)
    ms = (time.perf_counter() - t0) * 1e3
    count = swaths.sizeTotal()
    swept = sum(swaths[i][j].length() for i in range(swaths.size()) for j in range(swaths[i].size()))
    return {"f2c_length_m": float(route.length()), "f2c_swath_m": float(swept), "f2c_turns": max(0, count - 1),
            "f2c_passes": count, "f2c_cells": parts.size(), "f2c_ms": ms,
            "f2c_version": getattr(f2c, "__version__", "2.1.0")}
