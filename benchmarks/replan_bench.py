"""In-flight replanning benchmark (issue 4): incremental vs from scratch, pure and in-process.

For seeded dynamic missions (`random_mission(KINDS["dynamic"], seed)`) the vehicle is put in
mid-flight: the first stops of its initial plan are done and it is on the next leg. Then each
event kind is applied to the world model with `umca.modules.perception.apply_change` and the mission
is replanned with the agent's in-flight policy (`plan_dropping_unreachable`):

- incremental: as the agent does, the padded world of the mission flown (`routing.padded_world`)
  reused when the keep-outs did not change (new target, priority change), and updated when a
  no-fly zone is added (`path_planning.with_keepouts`: the new zone's corners and the pairs they
  see, the pairs it blocks dropped; the same graph as a rebuild, by a property test); in a world
  kept, the initial plan's stop graph too: only the vehicle's position and a new target are
  connected and solved (`path_planning.connect_stops(previous=...)`, also property-tested);
- from scratch: the same call without `space` (world rebuilt).

Also the full initial planning time (on the ground, from home), the paper's 1.8 s reference.
Timings are `time.perf_counter`, one untimed warm-up, then `--repeats` runs, median per
mission; tables show the median and p90 over missions. Success per event kind counts
"replanned", "replanned with drops" (naming what was dropped) and failures (with the reason).

Options: --seeds N (default 24), --repeats N (default 7), --json PATH.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import itertools
import json
import math
import statistics
import sys
import time
from collections import Counter
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402
import shapely  # noqa: E402
import yaml  # noqa: E402
from planning_bench import load, machine_info  # noqa: E402

from umca.agent.planner import StageTimes  # noqa: E402
from umca.modules.domain import parse_domain  # noqa: E402
from umca.modules.mission import Target  # noqa: E402
from umca.modules.perception import AddTarget, AddZone, SetPriorities, World, apply_change  # noqa: E402
from umca.modules.planning import PlanningFailure, VehicleSituation, plan_dropping_unreachable, plan_mission  # noqa: E402
from umca.modules.routing import padded_world, world_of  # noqa: E402
from umca.modules.scenarios import KINDS, random_mission, zone_across  # noqa: E402

KINDS_ORDER = ("new target", "no-fly zone", "priority")
DONE_STOPS = 2  # the vehicle has passed this many stops of its initial plan
LEG_FRACTION = 0.4  # and is this far along the next leg
PAPER = {"replan_ms": 600.0, "full_ms": 1800.0, "success": {"new target": 100, "no-fly zone": 92, "priority": 96}}


def NO_TIMER(_: str):
    return contextlib.nullcontext()


def timed(fn, repeats: int) -> tuple[float, float]:
    """Median total ms and median 'world' stage ms of ``fn(stage)`` over ``repeats`` runs."""
    totals, worlds = [], []
    for _ in range(repeats):
        timer = StageTimes()
        t0 = time.perf_counter()
        with contextlib.suppress(PlanningFailure):
            fn(timer.stage)
        totals.append((time.perf_counter() - t0) * 1e3)
        worlds.append(timer.ms.get("world", 0.0))
    return statistics.median(totals), statistics.median(worlds)


def point_along(path, fraction: float) -> tuple[float, float]:
    pts = np.asarray(path, dtype=float)
    seg = np.hypot(*np.diff(pts, axis=0).T)
    goal = fraction * seg.sum()
    for (a, b), s in zip(itertools.pairwise(pts), seg, strict=False):
        if goal <= s and s > 0:
            p = a + (b - a) * goal / s
            return (float(p[0]), float(p[1]))
        goal -= s
    return (float(pts[-1][0]), float(pts[-1][1]))


def free_point(spec, rng, avoid: list[tuple[float, float]]) -> tuple[float, float]:
    """A point clear of every obstacle and zone (margin + 10 m), away from home and the stops."""
    shapes = [shapely.Polygon(o.polygon) for o in (*spec.obstacles, *spec.no_fly_zones)]
    blocked = shapely.union_all([s.buffer(spec.safety_margin_m + 10) for s in shapes]) if shapes else shapely.Polygon()
    while True:
        p = rng.uniform(-60, 600, 2)
        q = (round(float(p[0]), 2), round(float(p[1]), 2))
        if not blocked.contains(shapely.Point(q)) and math.hypot(*q) > 20 and all(math.dist(q, a) > 15 for a in avoid):
            return q


def zone_ahead(spec, plan, k: int):
    """A zone (zone_across, default size) across the longest segment of the leg after the current one."""
    legs = plan.route.legs
    leg = legs[k + 1] if k + 1 < len(legs) else legs[k]
    path = leg.path
    segs = list(itertools.pairwise(path))
    a, b = max(segs, key=lambda s: math.dist(*s))
    return zone_across(spec, tuple(a), tuple(b), "NFZ-bench"), f"{leg.to}"


def outcome(fn) -> tuple[str, str]:
    try:
        plan = fn(None)
    except PlanningFailure as failure:
        return "failed", f"[{failure.stage}] {failure.reason}"
    if plan.dropped:
        return "replanned_with_drops", ", ".join(f"{t}: {why}" for t, why in sorted(plan.dropped.items()))
    return "replanned", ""


def bench_mission(seed: int, domain, repeats: int) -> dict:
    spec = random_mission(KINDS["dynamic"], seed)
    rng = np.random.default_rng(1000 + seed)
    plan_mission(spec, domain)  # warm-up
    initial_ms, initial_world = timed(lambda st: plan_mission(spec, domain, stage=st), repeats)
    base = padded_world(spec)  # the world the agent keeps (Agent._space_for)
    plan0 = plan_mission(spec, domain, space=base[1])
    order = plan0.route.order
    k = min(DONE_STOPS, len(order) - 1)
    done = frozenset(order[:k])
    position = point_along(plan0.route.legs[k].path, LEG_FRACTION)
    situation = VehicleSituation(position, airborne=True, done_stops=done)
    world = World(spec, done=done)
    stops = [w.at for w in spec.waypoints] + [t.at for t in spec.targets]

    events: dict[str, object] = {}
    events["new target"] = AddTarget(Target("T-new", free_point(spec, rng, stops), "photo"))
    zone, zone_leg = zone_ahead(spec, plan0, k)
    events["no-fly zone"] = AddZone(zone)
    pending = [s for s in order[k:] if s in {t.id for t in spec.targets}]
    if pending:
        top = max(t.priority for t in spec.targets)
        events["priority"] = SetPriorities({pending[-1]: top + 5})  # the last pending target first

    row = {
        "seed": seed,
        "name": spec.name,
        "stops": len(order),
        "done": sorted(done),
        "position": position,
        "initial_ms": initial_ms,
        "initial_world_ms": initial_world,
        "zone_leg": zone_leg,
        "events": {},
    }
    for kind, change in events.items():
        new_world, geometry = apply_change(world, change)
        nspec = new_world.spec
        # As the agent does (Agent._space_for, _plan_now): the padded world of the mission flown, reused
        # while the keep-outs stay, updated (routing.padded_world) when a zone is added; and the last
        # plan's stop graph, whose rows a replan in the same world keeps (path_planning.connect_stops).

        def incremental(st, nspec=nspec):
            with (st or NO_TIMER)("world"):
                space = padded_world(nspec, base)[1]
            return plan_dropping_unreachable(nspec, domain, situation, space=space, stage=st or NO_TIMER,
                                             previous=plan0.reach.graph)

        def scratch(st, nspec=nspec):
            return plan_dropping_unreachable(nspec, domain, situation, stage=st or NO_TIMER)

        result, detail = outcome(scratch)
        inc_result, _ = outcome(incremental)
        incr_ms, incr_world = timed(incremental, repeats)
        scr_ms, scr_world = timed(scratch, repeats)
        world_ms = statistics.median(_world_build(nspec) for _ in range(repeats)) if geometry else None
        row["events"][kind] = {
            "geometry": geometry,
            "result": result,
            "detail": detail,
            "incremental_result": inc_result,
            "incremental_ms": incr_ms,
            "incremental_world_ms": incr_world,
            "scratch_ms": scr_ms,
            "scratch_world_ms": scr_world,
            "world_of_ms": world_ms,
        }
    return row


def _world_build(spec) -> float:
    t0 = time.perf_counter()
    world_of(spec)
    return (time.perf_counter() - t0) * 1e3


def p90(xs: list[float]) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, math.ceil(0.9 * len(xs)) - 1)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=24)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    started = time.perf_counter()
    domain = parse_domain(yaml.safe_load((ROOT / "config" / "domain.yaml").read_text()))
    print(
        "\n".join(
            [
                "UMCA in-flight replanning benchmark (pure, in-process)",
                *machine_info(),
                f"command: {' '.join([Path(sys.executable).name, *sys.argv])}",
                f"missions: random_mission(dynamic, seed) for seeds 0..{args.seeds - 1}; vehicle airborne after "
                f"{DONE_STOPS} stops, {LEG_FRACTION:.0%} along the next leg; {args.repeats} repeats, median",
                "",
            ]
        ),
        flush=True,
    )
    rows = []
    for seed in range(args.seeds):
        gc.collect()
        rows.append(bench_mission(seed, domain, args.repeats))

    out = []
    head = (
        f"{'event':<13}{'n':>4}{'world':>9}{'incr med':>10}{'incr p90':>10}{'scr med':>9}{'scr p90':>9}"
        f"{'i.world':>9}{'s.world':>9}{'saved med':>11}{'saved vs full':>15}"
    )
    out += [
        "Table 1 - replanning compute time, ms (median / p90 over missions of per-mission medians)",
        head,
        "-" * len(head),
    ]
    init = [r["initial_ms"] for r in rows]
    init_world = [r["initial_world_ms"] for r in rows]
    out.append(
        f"{'initial plan':<13}{len(rows):>4}{'built':>9}{'':>10}{'':>10}{statistics.median(init):>9.2f}"
        f"{p90(init):>9.2f}{'':>9}{statistics.median(init_world):>9.2f}{'':>11}{'':>15}"
    )
    summary = {}
    for kind in KINDS_ORDER:
        evs = [(r, r["events"][kind]) for r in rows if kind in r["events"]]
        ok = [(r, e) for r, e in evs if e["result"] != "failed"]
        if not ok:
            continue
        inc = [e["incremental_ms"] for _, e in ok]
        scr = [e["scratch_ms"] for _, e in ok]
        wms = [e["scratch_world_ms"] for _, e in ok]
        iwms = [e["incremental_world_ms"] for _, e in ok]
        saved = [100 * (1 - e["incremental_ms"] / e["scratch_ms"]) for _, e in ok]
        vs_full = [100 * (1 - e["incremental_ms"] / r["initial_ms"]) for r, e in ok]
        geometry = ok[0][1]["geometry"]
        summary[kind] = dict(
            incr=statistics.median(inc),
            incr_p90=p90(inc),
            scratch=statistics.median(scr),
            scratch_p90=p90(scr),
            saved=statistics.median(saved),
            vs_full=statistics.median(vs_full),
            geometry=geometry,
        )
        out.append(
            f"{kind:<13}{len(ok):>4}{'updated' if geometry else 'cached':>9}{statistics.median(inc):>10.2f}"
            f"{p90(inc):>10.2f}{statistics.median(scr):>9.2f}{p90(scr):>9.2f}{statistics.median(iwms):>9.2f}{statistics.median(wms):>9.2f}"
            f"{statistics.median(saved):>10.0f}%{statistics.median(vs_full):>14.0f}%"
        )
    out += [
        "  world = the FreeSpace: cached from the initial plan, or updated from it (a zone added);",
        "  i.world / s.world = median 'world' stage of the incremental / from-scratch replan: world_of",
        "  (keep-outs + corner visibility graph; skipped when cached) + reachability (connecting the stops,",
        "  Dijkstra; always run). saved = 1 - incremental / from scratch per mission; saved vs full =",
        "  1 - incremental / initial plan; medians over missions",
    ]
    zone_world = [e["world_of_ms"] for r in rows for k, e in r["events"].items() if e["world_of_ms"] is not None]
    if zone_world:
        out.append(
            f"  no-fly zone: world_of(spec) alone (inflate + corner visibility) median "
            f"{statistics.median(zone_world):.2f} ms; the update instead is part of i.world"
        )

    out += [
        "",
        "Table 2 - replanning success per event kind (from-scratch result; incremental agreed on every event"
        if all(e["incremental_result"] == e["result"] for r in rows for e in r["events"].values())
        else "Table 2 - replanning success per event kind (WARNING: incremental and scratch disagree on some)",
    ]
    head2 = f"{'event':<13}{'n':>4}{'replanned':>11}{'with drops':>12}{'failed':>8}{'success':>9}{'paper':>7}"
    out += [head2, "-" * len(head2)]
    details = []
    for kind in KINDS_ORDER:
        evs = [(r, r["events"][kind]) for r in rows if kind in r["events"]]
        c = Counter(e["result"] for _, e in evs)
        n = len(evs)
        succ = 100 * (c["replanned"] + c["replanned_with_drops"]) / n if n else 0
        out.append(
            f"{kind:<13}{n:>4}{c['replanned']:>11}{c['replanned_with_drops']:>12}{c['failed']:>8}"
            f"{succ:>8.0f}%{PAPER['success'][kind]:>6}%"
        )
        for r, e in evs:
            if e["result"] != "replanned":
                details.append(f"  {kind}, {r['name']}: {e['result']}: {e['detail']}")
    skipped = [r["name"] for r in rows if "priority" not in r["events"]]
    if skipped:
        out.append(
            f"  priority not applicable (no target left after the first {DONE_STOPS} stops): {', '.join(skipped)}"
        )
    out += details

    out += ["", "Headline"]
    if summary:
        for kind, s in summary.items():
            out.append(
                f"  {kind}: incremental {s['incr']:.2f} ms (p90 {s['incr_p90']:.2f}) vs from scratch "
                f"{s['scratch']:.2f} ms (p90 {s['scratch_p90']:.2f}): {s['saved']:.0f}% saved; "
                f"{s['vs_full']:.0f}% less than the full initial plan"
            )
        out.append(
            f"  full initial plan: median {statistics.median(init):.2f} ms, p90 {p90(init):.2f} ms"
            f"  (paper: replanning {PAPER['replan_ms']:.0f} ms vs full {PAPER['full_ms']:.0f} ms, 67% less)"
        )
    out.append(f"benchmark wall time: {time.perf_counter() - started:.0f} s; load average at end: {load()}")
    print("\n".join(out), flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
