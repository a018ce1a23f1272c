"""``umca plan MISSION --out DIR``: plan offline and write the plan documents.

Writes ``mission.plan`` (QGroundControl), ``plan.json`` (the full report), ``map.png``,
``tree.png`` and ``tree.dot``. Exit 0 on success; 1 when the mission is infeasible (the reason
on stderr, ``failure.json`` in DIR, and no stale success files left behind); 2 for bad input.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

OUTPUTS = ("mission.plan", "plan.json", "map.png", "tree.png", "tree.dot")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mission", help="mission file (YAML or JSON, see README)")
    parser.add_argument("--out", default="out", metavar="DIR", help="output directory (default: ./out)")
    parser.add_argument("--zones", action="append", default=[], metavar="GEOJSON",
                        help="extra no-fly zones from a GeoJSON file (repeatable)")
    parser.add_argument("--domain", metavar="FILE", help="goal/task domain (default: the packaged config/domain.yaml)")
    parser.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4",
                        help="firmware type recorded in mission.plan (default: px4)")
    parser.add_argument("--no-images", action="store_true", help="skip map.png and tree.png (faster)")
    parser.add_argument("--quiet", action="store_true", help="print nothing on success")


def _write_atomic(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def _fail(message: str, code: int) -> int:
    print(f"umca plan: {message}", file=sys.stderr)
    return code


def _infeasible(out: Path, name: str, stage: str, reason: str, unreachable: dict[str, str],
                tree: dict[str, object] | None) -> int:
    for output in OUTPUTS:  # nothing that claims success may survive from an earlier run
        (out / output).unlink(missing_ok=True)
    report = {"version": 1, "ok": False, "mission": name, "stage": stage, "reason": reason,
              "unreachable": unreachable, "tree": tree}
    _write_atomic(out / "failure.json", json.dumps(report, indent=2).encode())
    return _fail(f"infeasible mission {name!r}: {reason}", 1)


def run(args: argparse.Namespace) -> int:
    from umca.agent.dialect import DIALECTS
    from umca.agent.mission_io import load_domain, load_mission
    from umca.agent.planner import timed_plan
    from umca.modules.domain import DomainError
    from umca.modules.feasibility import EnergyBudget, infeasibility
    from umca.modules.mission_schema import MissionError
    from umca.modules.plan_export import plan_report, qgc_plan
    from umca.modules.planning import PlanningFailure

    out = Path(args.out)
    try:
        domain = load_domain(args.domain)
        spec = load_mission(args.mission, zones_files=tuple(args.zones))
    except (MissionError, DomainError) as exc:
        return _fail(str(exc), 2)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return _fail(f"--out {out}: cannot create directory: {exc.strerror}", 2)
    try:
        plan, times = timed_plan(spec, domain)
    except PlanningFailure as failure:
        return _infeasible(out, spec.name, failure.stage, failure.reason, failure.unreachable,
                           failure.tree.to_dict() if failure.tree else None)
    budget = EnergyBudget(battery_fraction=None, drain_per_s=0.0, endurance_s=spec.vehicle.endurance_s,
                          max_range_m=spec.vehicle.max_range_m)
    beyond = infeasibility(plan.flight.distance_m, plan.flight.flight_time_s, budget)
    if beyond is not None:
        return _infeasible(out, spec.name, "feasibility", beyond, {}, plan.tree.to_dict())
    (out / "failure.json").unlink(missing_ok=True)
    firmware = DIALECTS[args.autopilot].mav_autopilot
    _write_atomic(out / "mission.plan", json.dumps(qgc_plan(plan, firmware_type=firmware), indent=2).encode())
    _write_atomic(out / "plan.json", json.dumps(plan_report(plan, times.as_dict()), indent=2).encode())
    _write_atomic(out / "tree.dot", plan.tree.to_dot().encode())
    if not args.no_images:
        try:
            from umca.ground.render import render_map, render_tree
        except ImportError:  # the pictures are the ground side's (umca-ground, Pillow), not every companion computer's
            for name in ("map.png", "tree.png"):
                (out / name).unlink(missing_ok=True)
            print("umca plan: map.png and tree.png skipped (the pictures need umca-ground and Pillow: "
                  "pip install 'umca[demo]')",
                  file=sys.stderr)
        else:
            render_map(out / "map.png", spec, plan.route, coverages={a: p.coverage for a, p in plan.areas.items()})
            render_tree(out / "tree.png", plan.tree)
    if not args.quiet:
        s = plan.route
        print(f"{spec.name}: {len(s.order)} stops in order {' '.join(s.order)}")
        print(f"  route {s.length_m:.1f} m, est. flight {plan.flight.flight_time_s:.0f} s, "
              f"{len(plan.flight.items)} mission items, {len(plan.flight.fence)} fence items")
        print(f"  goal tree {plan.tree.size} nodes / {plan.tree.levels} levels; "
              f"order {'optimal' if s.exact else 'near-optimal (local search)'}")
        for area_id, area in plan.areas.items():
            c = area.coverage
            print(f"  {c.kind} {area_id}: {len(c.passes)} passes {c.spacing_m:.1f} m apart, {c.length_m:.0f} m, "
                  f"camera every {c.trigger_m:.1f} m" if c.trigger_m > 0 else
                  f"  {c.kind} {area_id}: {len(c.passes)} legs, {c.length_m:.0f} m, no camera triggering")
            for loss in area.losses():
                print(f"  warning: {loss}")
        print("  planning " + ", ".join(f"{k} {v:.2f} ms" for k, v in times.as_dict().items()))
        print(f"  wrote {', '.join(n for n in OUTPUTS if (out / n).exists())} in {out}")
    return 0
