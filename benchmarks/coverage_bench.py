"""Coverage planning benchmark (issue 23): plan time of a large survey, the in-flight replan of its rest.

The issue's figures: a 1 km² survey with 5 holes at 2 cm/px plans in <= 50 ms; the replan of the rest
of a survey after a new zone in <= 20 ms. Seeded areas (`--seeds`): a 1 km x 1 km square turned by a
random angle with its corners pushed in or out (a quadrilateral, some concave), five square holes of
30-80 m, two no-fly zones across it; a 1-inch 20 MP camera (13.2 x 8.8 mm, 8.8 mm lens, 5472 x 3648 px)
at 2 cm/px, 70 % side and 80 % front overlap (lines 32.8 m apart, a photo every 14.6 m, 73 m up).
The replan: a 120 m zone dropped on the survey's middle when a third of its passes are flown.

Timings: `time.perf_counter`, one warm-up, then `--repeats` runs, median per area; the table shows
the median and worst over areas. With `fields2cover` importable (see docs/benchmark.md for building
it), the same areas are also planned with Fields2Cover and the path lengths and turns compared.

Options: --seeds N (default 12), --repeats N (default 5), --json PATH.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import dataclasses  # noqa: E402

import numpy as np  # noqa: E402
import shapely  # noqa: E402

from umca.agent.mission_io import load_domain  # noqa: E402
from umca.modules.coverage import plan_area, remaining  # noqa: E402
from umca.modules.mission import Camera, GeoPoint, MissionSpec, NoFlyZone, SurveyArea  # noqa: E402
from umca.modules.path_planning import Keepout, build_free_space, with_keepouts  # noqa: E402
from umca.modules.planning import plan_mission  # noqa: E402

CAMERA = Camera(13.2, 8.8, 8.8, 5472, 3648)
MARGIN_M = 5.0


def survey(seed: int) -> tuple[SurveyArea, list[Keepout]]:
    rng = np.random.default_rng(seed)
    turn = rng.uniform(0, math.pi / 2)
    corners = np.array([[-500, -500], [500, -500], [500, 500], [-500, 500]], dtype=float)
    corners += rng.uniform(-60, 60, (4, 2))
    rot = np.array([[math.cos(turn), -math.sin(turn)], [math.sin(turn), math.cos(turn)]])
    shell = corners @ rot.T
    polygon = shapely.Polygon(shell)
    holes: list[shapely.Polygon] = []
    while len(holes) < 5:
        c = rng.uniform(-380, 380, 2) @ rot.T
        half = rng.uniform(15, 40)
        hole = shapely.box(c[0] - half, c[1] - half, c[0] + half, c[1] + half)
        if polygon.buffer(-20).contains(hole) and all(hole.distance(h) > 20 for h in holes):
            holes.append(hole)
    zones = []
    for k in range(2):
        c = rng.uniform(-350, 350, 2) @ rot.T
        half = rng.uniform(20, 50)
        box = shapely.box(c[0] - half, c[1] - half, c[0] + half, c[1] + half)
        zones.append(Keepout(f"Z{k + 1}", "no-fly zone", tuple(map(tuple, list(box.exterior.coords)[:-1]))))
    area = SurveyArea(id=f"S{seed}", polygon=tuple(map(tuple, shell.tolist())),
                      holes=tuple(tuple(map(tuple, list(h.exterior.coords)[:-1])) for h in holes),
                      camera=CAMERA, gsd_cm=2.0, side_overlap=0.7, front_overlap=0.8)
    return area, zones


def timed(fn, repeats: int) -> float:  # type: ignore[no-untyped-def]
    fn()
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        runs.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(runs)


def bench(seed: int, repeats: int) -> dict:
    area, zones = survey(seed)
    space = build_free_space(zones, MARGIN_M)
    coverage = plan_area(area, space, altitude_m=30.0)
    plan_ms = timed(lambda: plan_area(area, space, altitude_m=30.0), repeats)
    centre = shapely.Polygon(area.polygon).centroid
    new_zone = Keepout("NEW", "no-fly zone", tuple(map(tuple, list(
        shapely.box(centre.x - 60, centre.y - 60, centre.x + 60, centre.y + 60).exterior.coords)[:-1])))
    done = len(coverage.passes) // 3

    def replan():  # type: ignore[no-untyped-def]
        # As in flight: the world with the new zone (the corner graph updated, as the agent does), then the rest.
        return remaining(coverage, done, with_keepouts(space, [new_zone]))

    left = replan()
    replan_ms = timed(replan, repeats)
    polygon = shapely.Polygon(area.polygon, [list(h) for h in area.holes])
    covered = polygon.intersection(coverage.footprints()).area
    margins = shapely.union_all([shapely.Polygon(z.polygon).buffer(space.clearance_m) for z in zones])
    surveyable = polygon.difference(margins).area
    row = {
        "seed": seed,
        "area_m2": polygon.area,
        "passes": len(coverage.passes),
        "turns": coverage.turns,
        "length_m": coverage.length_m,
        "pass_m": coverage.pass_m,
        "angle_deg": coverage.angle_deg,
        "cells": len({p.cell for p in coverage.passes}),
        "coverage_of_surveyable": min(1.0, polygon.difference(margins).intersection(coverage.footprints()).area
                                      / surveyable),
        "covered_m2": covered,
        "plan_ms": plan_ms,
        "replan_ms": replan_ms,
        "replan_passes_left": len(left.coverage.passes) if left.coverage else 0,
        "replan_newly_lost_m2": left.newly_lost_m2,
    }
    # The whole planning chain on a mission of this survey alone (coverage, world, goal tree with a
    # sub-goal per pass, tour, items with the camera triggering, validation): what `umca plan` costs.
    spec = MissionSpec(origin=GeoPoint(47.397742, 8.545594, 488.0), name=f"survey-{seed}", home=(-700.0, -700.0),
                       no_fly_zones=tuple(NoFlyZone(z.id, z.polygon) for z in zones), areas=(area,),
                       vehicle=dataclasses.replace(MissionSpec(GeoPoint(0, 0)).vehicle, max_mission_items=5000))
    domain = load_domain()
    row["chain_ms"] = timed(lambda: plan_mission(spec, domain), max(3, repeats // 3))
    row.update(fields2cover(area, zones, coverage))
    return row


def fields2cover(area: SurveyArea, zones: list[Keepout], coverage) -> dict:  # type: ignore[no-untyped-def]
    """The same area (holes and the zones' margins cut out) planned by Fields2Cover, if installed."""
    try:
        from f2c_compare import plan_with_fields2cover  # benchmarks/f2c_compare.py
    except ImportError:
        return {}
    return plan_with_fields2cover(area, zones, MARGIN_M, coverage.spacing_m)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=12)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    t0 = time.perf_counter()
    rows = [bench(seed, args.repeats) for seed in range(args.seeds)]
    print(f"{'seed':>4} {'km²':>5} {'cells':>5} {'passes':>6} {'turns':>5} {'length km':>9} {'cover %':>7} "
          f"{'plan ms':>7} {'replan ms':>9} {'lost m²':>8}" + (f" {'F2C cells':>9} {'F2C passes':>10} {'F2C km':>6} "
                                                              f"{'F2C ms':>7}" if "f2c_ms" in rows[0] else ""))
    for r in rows:
        print(f"{r['seed']:>4} {r['area_m2'] / 1e6:>5.2f} {r['cells']:>5} {r['passes']:>6} {r['turns']:>5} "
              f"{r['length_m'] / 1e3:>9.2f} {100 * r['coverage_of_surveyable']:>7.2f} {r['plan_ms']:>7.1f} "
              f"{r['replan_ms']:>9.1f} {r['replan_newly_lost_m2']:>8.0f}"
              + (f" {r['f2c_cells']:>9} {r['f2c_passes']:>10} {r['f2c_length_m'] / 1e3:>6.2f} {r['f2c_ms']:>7.0f}"
                 if "f2c_ms" in r else ""))
    for key, goal in (("plan_ms", 50.0), ("replan_ms", 20.0)):
        xs = [r[key] for r in rows]
        print(f"{key}: median {statistics.median(xs):.1f} ms, worst {max(xs):.1f} ms (goal <= {goal:.0f} ms)")
    chain = [r["chain_ms"] for r in rows]
    print(f"chain_ms (plan_mission: the survey through the whole chain, items and validation): median "
          f"{statistics.median(chain):.1f} ms, worst {max(chain):.1f} ms")
    cover = [r["coverage_of_surveyable"] for r in rows]
    print(f"coverage of the surveyable area (footprints of the passes): median {100 * statistics.median(cover):.2f} %, "
          f"worst {100 * min(cover):.2f} %")
    if rows and "f2c_length_m" in rows[0]:
        ratio_len = [r["length_m"] / r["f2c_length_m"] for r in rows]
        ratio_turn = [r["turns"] / max(1, r["f2c_turns"]) for r in rows]
        ratio_swept = [r["pass_m"] / r["f2c_swath_m"] for r in rows]
        print(f"vs Fields2Cover {rows[0]['f2c_version']}: length ratio median {statistics.median(ratio_len):.3f} "
              f"worst {max(ratio_len):.3f}; turns ratio median {statistics.median(ratio_turn):.3f} "
              f"worst {max(ratio_turn):.3f}; swept (passes / swaths) median {statistics.median(ratio_swept):.3f} "
              f"worst {max(ratio_swept):.3f}; F2C time median {statistics.median(r['f2c_ms'] for r in rows):.1f} ms")
    else:
        print("Fields2Cover: not importable here, comparison skipped (docs/benchmark.md says how to build it)")
    print(f"benchmark wall time: {time.perf_counter() - t0:.0f} s; load average at end: "
          + " ".join(f"{x:.2f}" for x in os.getloadavg()))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
