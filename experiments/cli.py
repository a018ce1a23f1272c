"""``umca experiment``: fly the paper's evaluation campaign through the real agent and report it.

    umca experiment --campaign paper --out out/paper            # Table 1: 50 missions x 4 strategies
    umca experiment --campaign large --runs 1000 --jobs 2 --out out/large --strategies ours

Re-running with the same ``--out`` keeps the finished runs and flies only the rest.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import resource
import signal
import sys
import time
from collections.abc import Coroutine
from pathlib import Path
from typing import Any

CAMPAIGN_RUNS = {"paper": 50, "large": 1000, "areas": 12}
CAMPAIGN_STRATEGIES = {"paper": "ours,fixed,regenerate,distance", "large": "ours", "areas": "ours"}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--campaign",
        choices=tuple(CAMPAIGN_RUNS),
        default="paper",
        help="paper: Table 1 (basic 20, complex 20, dynamic 10); large: the same proportions, 1000 missions by "
        "default; areas: surveys with holes, searches, corridors, surveys with a zone announced mid-flight (12)",
    )
    parser.add_argument("--runs", type=int, help="missions to draw (default: 50 for paper, 1000 for large)")
    parser.add_argument(
        "--seed", type=int, default=1, help="campaign seed: the same seed, the same missions and events"
    )
    parser.add_argument("--jobs", type=int, default=1, help="flights in parallel (default 1)")
    parser.add_argument("--out", required=True, metavar="DIR", help="results directory (resumed if it exists)")
    parser.add_argument(
        "--flavour",
        choices=("px4", "ardupilot", "both", "px4-sitl", "ardupilot-sitl"),
        default="px4",
        help="simulated autopilot (default px4), or a real SITL: px4-sitl (PX4_AUTOPILOT_DIR), ardupilot-sitl "
        "(ARDUPILOT_DIR or ARDUPILOT_BIN), flown at 5x, one at a time, judged from its ground-station link",
    )
    parser.add_argument("--speedup", type=float, default=20.0, help="simulation speed-up (default 20)")
    parser.add_argument(
        "--strategies",
        help="comma-separated, of ours, fixed, regenerate, distance (default: all four for paper, ours for large)",
    )
    parser.add_argument(
        "--check-speedup",
        type=float,
        metavar="X",
        help="also fly the first 50 missions with 'ours' at this second speed-up and compare",
    )
    parser.add_argument(
        "--check-missions",
        choices=("paper", "dynamic", "all"),
        default="paper",
        help="which missions --check-speedup flies again: the paper's 50 (default), every dynamic one, or all",
    )
    parser.add_argument(
        "--missions", metavar="ID,ID", help="fly only these missions of the campaign (e.g. dynamic-0003)"
    )
    parser.add_argument(
        "--no-reuse",
        action="store_true",
        help="a new simulator process for every flight (default: one per job, a fresh vehicle in it each flight; "
        "the broker is one per job either way)",
    )
    parser.add_argument("--report-only", action="store_true", help="rebuild results.json and the report from runs/")
    parser.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="fly each run as a task on this Dask cluster (pip install 'umca[cluster]'; see docs/experiments.md), "
        "the results streamed into --out; default: here, --jobs at a time",
    )


def run(args: argparse.Namespace) -> int:
    from umca.experiments.flight import STRATEGIES

    strategies = [s.strip() for s in (args.strategies or CAMPAIGN_STRATEGIES[args.campaign]).split(",") if s.strip()]
    unknown = [s for s in strategies if s not in STRATEGIES]
    if unknown:
        print(
            f"umca experiment: --strategies: unknown {', '.join(unknown)} (expected {', '.join(STRATEGIES)})",
            file=sys.stderr,
        )
        return 2
    runs = args.runs if args.runs is not None else CAMPAIGN_RUNS[args.campaign]
    if (
        runs < 1
        or args.jobs < 1
        or not 0 < args.speedup <= 100
        or (args.check_speedup is not None and not 0 < args.check_speedup <= 100)
    ):
        print("umca experiment: --runs and --jobs must be >= 1, speed-ups in (0, 100]", file=sys.stderr)
        return 2
    if args.scheduler is not None and (why := _bad_scheduler(args)) is not None:
        print(f"umca experiment: --scheduler: {why}", file=sys.stderr)
        return 2
    try:
        return asyncio.run(_terminable(_experiment(args, runs, strategies)))
    except asyncio.CancelledError:
        print(f"umca experiment: terminated; the runs flown so far are kept in {args.out} "
              f"(the same command resumes)", file=sys.stderr)
        return 128 + signal.SIGTERM


def _bad_scheduler(args: argparse.Namespace) -> str | None:
    """Why ``--scheduler`` cannot be used as given, or None."""
    scheme, _, rest = args.scheduler.partition("://")
    host, _, port = rest.rpartition(":")
    if scheme not in ("tcp", "tls") or not host or not port.isdigit() or not 0 < int(port) < 65536:
        return f"expected tcp://HOST:PORT (a Dask scheduler's address), got {args.scheduler!r}"
    if args.flavour.endswith("-sitl"):
        return f"--flavour {args.flavour}: a real SITL is flown here, one at a time, not on a cluster"
    import importlib.util

    if importlib.util.find_spec("distributed") is None:
        return "Dask's distributed package is not installed here: pip install 'umca[cluster]'"
    return None


async def _terminable(work: Coroutine[Any, Any, int]) -> int:
    """``work``, cancelled by SIGTERM as Ctrl-C cancels it: its flights' agents, simulators, SITLs
    and brokers are stopped on the way out (the default SIGTERM left them running)."""
    task = asyncio.ensure_future(work)
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, task.cancel)
    return await task


def _cpu_used() -> dict[str, float]:
    """CPU seconds of this process (the operator, judging, report) and of its finished children
    (agents, simulators, brokers), user + system."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return {"self": round(me.ru_utime + me.ru_stime, 1), "children": round(kids.ru_utime + kids.ru_stime, 1)}


def _previous_invocations(out: Path) -> list[dict]:
    try:
        return list(json.loads((out / "results.json").read_text())["meta"].get("invocations", []))
    except (OSError, ValueError, KeyError):
        return []


def _invocation(meta: dict) -> dict:
    """What one invocation did, kept in results.json across resumes: a campaign flown in pieces
    says how long each piece took."""
    return {
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "flown": meta["flown_this_invocation"],
        "wall_s": meta["wall_s_this_invocation"],
        "cpu_s": meta["cpu_s_this_invocation"],
        "jobs": meta["jobs"],
        "scheduler": meta.get("scheduler"),
        "speedup": meta["speedup"],
        "check_speedup": meta["check_speedup"],
        "reuse": meta["reuse"],
        "load_avg_at_end": meta["load_avg_at_end"],
    }


async def _experiment(args: argparse.Namespace, runs: int, strategies: list[str]) -> int:
    from umca.agent.mission_io import load_domain
    from umca.experiments.areas import build_area_campaign
    from umca.experiments.campaign import build_campaign, table1_subset
    from umca.experiments.flight import Disturbances, flavour_speedup
    from umca.experiments.report import write_outputs
    from umca.experiments.runner import RunPlan, finished, run_all, write_inputs

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    build = build_area_campaign if args.campaign == "areas" else build_campaign
    cases = build(runs, args.seed, load_domain())
    if args.missions:
        wanted = {m.strip() for m in args.missions.split(",") if m.strip()}
        missing = wanted - {c.id for c in cases}
        if missing:
            print(f"umca experiment: --missions: not in this campaign: {', '.join(sorted(missing))}", file=sys.stderr)
            return 2
        cases = [c for c in cases if c.id in wanted]
    write_inputs(out, cases)
    flavours = ["px4", "ardupilot"] if args.flavour == "both" else [args.flavour]
    if args.flavour.endswith("-sitl") and args.jobs != 1:
        print(f"umca experiment: --flavour {args.flavour} flies one SITL at a time: --jobs 1", file=sys.stderr)
        args.jobs = 1
    speedups = {f: flavour_speedup(f, args.speedup) for f in flavours}
    for f, x in speedups.items():
        if x != args.speedup:
            why = "the speed-up its SITL tests fly at"
            print(f"umca experiment: the {f} flavour flies at {x:g}x, not {args.speedup:g}x ({why})", file=sys.stderr)
    plan = [RunPlan(c, s, f, speedups[f]) for c in cases for s in strategies for f in flavours]
    if args.check_speedup is not None:
        tag = f"x{args.check_speedup:g}"
        check_x = flavour_speedup(flavours[0], args.check_speedup)
        again = {
            "paper": table1_subset(cases),
            "dynamic": [c for c in cases if c.category == "dynamic"],
            "all": cases,
        }[args.check_missions]
        plan += [RunPlan(c, "ours", flavours[0], check_x, tag) for c in again]
    disturbances = Disturbances()
    before = {p.id for p in plan if finished(out, p) is not None}
    if args.report_only:
        records = [r for p in plan if (r := finished(out, p)) is not None]
        if not records:
            print(f"umca experiment: --report-only: no finished run of this campaign in {out} "
                  f"(flown with other --flavour, --strategies or --runs?)", file=sys.stderr)
            return 2
    elif args.scheduler is not None:
        from umca.experiments.cluster import run_on_cluster

        try:
            records = await run_on_cluster(out, plan, args.scheduler, disturbances)
        except (OSError, TimeoutError) as exc:
            print(f"umca experiment: --scheduler {args.scheduler}: cannot reach the Dask scheduler: {exc}",
                  file=sys.stderr)
            return 2
    else:
        records = await run_all(out, plan, args.jobs, disturbances, reuse=not args.no_reuse)
    meta = {
        "campaign": args.campaign,
        "seed": args.seed,
        "runs_requested": runs,
        "strategies": strategies,
        "flavours": flavours,
        "speedup": args.speedup,
        "check_speedup": args.check_speedup,
        "check_missions": args.check_missions,
        "flavour_speedups": speedups,
        "jobs": args.jobs,
        "scheduler": args.scheduler,
        "reuse": not args.no_reuse,
        "disturbances": disturbances.__dict__
        if hasattr(disturbances, "__dict__")
        else {k: getattr(disturbances, k) for k in disturbances.__slots__},
        "wall_s_this_invocation": round(time.monotonic() - started, 1),
        "cpu_s_this_invocation": _cpu_used(),
        "load_avg_at_end": [round(x, 2) for x in os.getloadavg()],
        "flown_this_invocation": 0 if args.report_only else sum(1 for p in plan if p.id not in before),
    }
    meta["invocations"] = [*_previous_invocations(out), *([] if args.report_only else [_invocation(meta)])]
    write_outputs(out, meta, records)
    ours = [r for r in records if r["strategy"] == "ours" and not r["tag"] and r["feasible"]]
    done = sum(r["completed"] for r in ours)
    print(
        f"umca experiment: {len(records)} runs in {out}; ours completed {done}/{len(ours)} feasible missions; "
        f"report {out / 'report.md'}"
    )
    print(json.dumps({"wall_s": meta["wall_s_this_invocation"]}))
    return 0
