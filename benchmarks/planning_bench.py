"""Planning-chain benchmark (issue 2, item 9). A script, not a test: `make bench`.

Seeded scenarios of the paper's Table 1 sizes and large ones; for each mission the whole chain
(`plan_mission`, world built from scratch) is run several times and the median of each stage is
kept. Route lengths are checked against the exact optimum (brute force over the precedence-
respecting permutations on the same obstacle-aware distance matrix) and against the paper's
phase 1 (nearest-neighbour "distance sorting"); large missions against OR-Tools (guided local
search) on the same matrix. A peer pipeline from public libraries (extremitypathfinder distances
+ exact / OR-Tools ordering) runs in its own interpreter (.venv-peers) in the same run.

Options: --quick (fewer seeds, for a smoke run), --no-peer, --json PATH (raw results).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import gc
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))

import yaml  # noqa: E402
from bench_common import exact_order, nearest_neighbour_order, ortools_order, tour_length  # noqa: E402

from umca.agent.planner import StageTimes  # noqa: E402
from umca.modules.domain import parse_domain  # noqa: E402
from umca.modules.path_planning import QUAD_SEGS, slack_for  # noqa: E402
from umca.modules.planning import plan_mission  # noqa: E402
from umca.modules.routing import HOME  # noqa: E402
from umca.modules.scenarios import KINDS, random_mission  # noqa: E402

STAGES = ("world", "decision", "task_planning", "path_planning", "trajectory", "validation")
SHORT = {"world": "world", "decision": "DMM", "task_planning": "TPM", "path_planning": "PPM",
         "trajectory": "TGM", "validation": "valid"}
PEER_PY = ROOT / ".venv-peers" / "bin" / "python"
ORTOOLS_LIMIT_S = 3.0


@dataclass(frozen=True)
class Suite:
    label: str
    kind: str
    seeds: int
    repeats: int
    kwargs: dict = field(default_factory=dict)
    large: bool = False
    peer_seeds: int | None = None  # None: all seeds
    peer_repeats: int = 3


SUITES = (
    Suite("basic", "basic", 20, 7),
    Suite("complex", "complex", 20, 7),
    Suite("dynamic", "dynamic", 10, 7),
    Suite("complex 8/7", "complex", 20, 7, dict(waypoints=5, targets=3, obstacles=7)),
    Suite("large", "large", 5, 3, dict(constraints=False), large=True, peer_seeds=1, peer_repeats=1),
    Suite("large+constr", "large", 3, 3, dict(constraints=True), large=True, peer_seeds=0),
)


def machine_info() -> list[str]:
    cpu = platform.processor() or "?"
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    vers = ", ".join(f"{p} {version(p)}" for p in ("numpy", "shapely", "scipy", "ortools"))
    return [f"date: {dt.datetime.now().astimezone().isoformat(timespec='seconds')}",
            f"cpu: {cpu} ({os.cpu_count()} logical CPUs); {platform.system()} {platform.release()}",
            f"python: {platform.python_version()} ({sys.executable}); {vers}",
            f"load average at start (1/5/15 min): {load()} - other processes share these CPUs"]


def load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "?"


def indices(plan) -> tuple[list[int], dict[int, set[int]], int | None]:
    reach = plan.reach
    visits = [reach.index(s) for s in plan.tasks.stops]
    before = {reach.index(s): {reach.index(p) for p in plan.tasks.precedence.get(s, ())} for s in plan.tasks.stops}
    end = reach.index(HOME) if plan.route.legs and plan.route.legs[-1].to == HOME else None
    return visits, before, end


def measure(spec, domain, repeats: int):
    plan_mission(spec, domain)  # warm-up (imports, caches); not timed
    runs = []
    plan = None
    for _ in range(repeats):
        timer = StageTimes()
        t0 = time.perf_counter()
        plan = plan_mission(spec, domain, stage=timer.stage)
        timer.ms["total"] = (time.perf_counter() - t0) * 1e3
        runs.append(timer.ms)
    med = {k: statistics.median(r.get(k, 0.0) for r in runs) for k in (*STAGES, "total")}
    return plan, med


def peer_request(plan, key: str, large: bool, repeats: int) -> dict:
    spec = plan.spec
    space = plan.space
    margin = space.margin_m
    radius = (margin + slack_for(margin)) / math.cos(math.pi / (4 * QUAD_SEGS))
    keep = [list(map(list, k.polygon)) for k in space.keepouts]
    points = plan.reach.graph.points.tolist()
    visits, before, end = indices(plan)
    pairs = [[p, v] for v, ps in before.items() for p in ps]
    return {"key": key, "points": points, "keepouts": keep, "radius": radius, "quad_segs": QUAD_SEGS,
            "before": pairs, "return_home": end is not None, "large": large, "repeats": repeats,
            "margin": margin, "stops": len(visits), "name": spec.name}


def run_peer(requests: list[dict]) -> tuple[dict, dict[str, dict], str | None]:
    if not requests:
        return {}, {}, None
    if not PEER_PY.exists():
        return {}, {}, f"peer interpreter {PEER_PY} missing (make bench creates it)"
    proc = subprocess.run([str(PEER_PY), str(HERE / "peer_pipeline.py")], input=json.dumps({"missions": requests}),
                          capture_output=True, text=True, timeout=1200)
    if proc.returncode != 0:
        return {}, {}, f"peer pipeline failed: {proc.stderr.strip().splitlines()[-1:]}"
    out = json.loads(proc.stdout)
    return out["versions"], {r["key"]: r for r in out["results"]}, None


def matrix_deviation(ours, theirs) -> float:
    """Largest relative difference between our distance matrix and the peer's (inf = no path)."""
    worst = 0.0
    for i, row in enumerate(theirs):
        for j, t in enumerate(row):
            o = float(ours[i][j])
            if t is None or not math.isfinite(o):
                if (t is None) != (not math.isfinite(o)):
                    return math.inf
                continue
            worst = max(worst, abs(t - o) / max(o, 1.0))
    return worst


def fmt(x: float | None, nd: int = 1) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:.{nd}f}"


def med(xs):
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 seeds per suite, fewer repeats")
    ap.add_argument("--no-peer", action="store_true")
    ap.add_argument("--json", type=Path, help="write raw per-mission results here")
    args = ap.parse_args()
    started = time.perf_counter()
    domain = parse_domain(yaml.safe_load((ROOT / "config" / "domain.yaml").read_text()))
    lines = ["UMCA planning-chain benchmark", *machine_info(),
             f"command: {' '.join([Path(sys.executable).name, *sys.argv])}", ""]
    print("\n".join(lines), flush=True)

    rows: dict[str, list[dict]] = {}
    requests: list[dict] = []
    matrices: dict[str, object] = {}
    for suite in SUITES:
        seeds = 3 if args.quick else suite.seeds
        repeats = 3 if args.quick else suite.repeats
        rows[suite.label] = []
        for seed in range(seeds):
            spec = random_mission(KINDS[suite.kind], seed, **suite.kwargs)
            gc.collect()
            plan, times = measure(spec, domain, repeats)
            dist = plan.reach.graph.distance
            visits, before, end = indices(plan)
            ours = tour_length(dist, 0, [plan.reach.index(s) for s in plan.route.order], end)
            row = {"suite": suite.label, "seed": seed, "name": spec.name, "stops": len(visits),
                   "obstacles": len(spec.obstacles), "blocking": len(spec.blocking_obstacles()),
                   "times": times, "tree_size": plan.tree.size, "levels": plan.tree.levels,
                   "commands": plan.tasks.command_count, "items": len(plan.flight.items),
                   "length": ours, "route_length_m": plan.route.length_m, "exact_flag": plan.route.exact}
            _, nn_len = nearest_neighbour_order(dist, 0, visits, end, before)
            row["nn_ratio"] = nn_len / ours
            if not suite.large:
                t0 = time.perf_counter()
                ex = exact_order(dist, 0, visits, end, before)
                row["brute_ms"] = (time.perf_counter() - t0) * 1e3
                if ex is not None:
                    row["opt_ratio"] = ours / ex[1]
                    row["nn_opt_ratio"] = nn_len / ex[1]
                    row["brute_nodes"] = ex[2]
            elif suite.kwargs.get("constraints") is False and end is not None:
                t0 = time.perf_counter()
                _, ort = ortools_order(dist, 0, visits, end, time_limit_s=0.3 if args.quick else ORTOOLS_LIMIT_S)
                row["ortools_ms"] = (time.perf_counter() - t0) * 1e3
                row["ortools_len"] = ort
                row["gap_pct"] = (ours / ort - 1) * 100
            rows[suite.label].append(row)
            peer_seeds = seeds if suite.peer_seeds is None else min(seeds, suite.peer_seeds)
            if not args.no_peer and seed < peer_seeds:
                requests.append(peer_request(plan, f"{suite.label}#{seed}", suite.large,
                                             1 if args.quick else suite.peer_repeats))
                matrices[f"{suite.label}#{seed}"] = dist
        print(f"  measured {suite.label}: {seeds} missions", flush=True)

    peer_versions, peer, peer_error = ({}, {}, "skipped (--no-peer)") if args.no_peer else run_peer(requests)
    for label, rs in rows.items():
        for r in rs:
            p = peer.get(f"{label}#{r['seed']}")
            if p is None:
                continue
            if "error" in p:
                r["peer_error"] = p["error"]
                continue
            r["peer"] = {k: p[k] for k in ("dist_ms", "order_ms", "total_ms", "length", "unreachable_pairs")}
            r["peer_len_ratio"] = p["length"] / r["length"]
            r["dist_dev"] = matrix_deviation(matrices[f"{label}#{r['seed']}"], p["distance"])

    # --- table 1: timings (median over missions of each mission's median over repeats) -------
    out = []
    head = (f"{'suite':<13}{'n':>3}{'stops':>7}{'obst':>6}" + "".join(f"{SHORT[s]:>7}" for s in STAGES)
            + f"{'total':>8}{'p90':>8}{'max':>8}{'tree':>7}{'lvl':>5}{'cmds':>6}{'items':>6}")
    out += ["Table 1 - our chain, median ms per stage (whole chain from scratch, world included)", head,
            "-" * len(head)]
    for label, rs in rows.items():
        tot = sorted(r["times"]["total"] for r in rs)
        p90 = tot[min(len(tot) - 1, math.ceil(0.9 * len(tot)) - 1)]
        rng = lambda key, rs=rs: f"{min(r[key] for r in rs)}-{max(r[key] for r in rs)}"  # noqa: E731
        out.append(f"{label:<13}{len(rs):>3}{rng('stops'):>7}{rng('obstacles'):>6}"
                   + "".join(f"{fmt(med(r['times'][s] for r in rs), 2):>7}" for s in STAGES)
                   + f"{fmt(med(tot), 2):>8}{fmt(p90, 2):>8}{fmt(tot[-1], 2):>8}{rng('tree_size'):>7}"
                   f"{rng('levels'):>5}{rng('commands'):>6}{rng('items'):>6}")
    # --- table 2: route quality ------------------------------------------------------------
    head2 = (f"{'suite':<13}{'n':>3}{'exact':>7}{'opt max':>9}{'opt med':>9}{'NN/opt med':>11}{'NN/opt max':>11}"
             f"{'brute ms':>10}{'OR-T gap% med':>14}{'max':>7}")
    out += ["", "Table 2 - route length: ours / exact optimum (brute force), nearest-neighbour / optimum, "
            f"gap to OR-Tools GLS ({ORTOOLS_LIMIT_S:g} s)", head2, "-" * len(head2)]
    for label, rs in rows.items():
        ex = [r for r in rs if "opt_ratio" in r]
        gaps = [r["gap_pct"] for r in rs if "gap_pct" in r]
        nn_key = "nn_opt_ratio" if ex else "nn_ratio"
        nn_vals = [r[nn_key] for r in rs if nn_key in r]
        out.append(f"{label:<13}{len(rs):>3}{len(ex):>4}/{len(rs):<2}"
                   f"{fmt(max((r['opt_ratio'] for r in ex), default=None), 4):>9}"
                   f"{fmt(med(r['opt_ratio'] for r in ex), 4):>9}"
                   f"{fmt(med(nn_vals), 3):>11}{fmt(max(nn_vals, default=None), 3):>11}"
                   f"{fmt(med(r.get('brute_ms') for r in rs), 1):>10}"
                   f"{fmt(med(gaps), 2):>14}{fmt(max(gaps, default=None), 2):>7}")
    # --- table 3: peer ---------------------------------------------------------------------
    head3 = (f"{'suite':<13}{'n':>3}{'ours ms':>9}{'peer dist':>11}{'peer order':>11}{'peer total':>11}"
             f"{'speed-up':>9}{'peer/ours len':>15}{'max':>8}{'dist dev':>10}")
    out += ["", "Table 3 - peer pipeline (extremitypathfinder distances + exact ordering; OR-Tools for large), "
            "same missions, same run; median ms", head3, "-" * len(head3)]
    if peer_error:
        out.append(f"peer pipeline: NOT RUN - {peer_error}")
    for label, rs in rows.items():
        pr = [r for r in rs if "peer" in r]
        errs = [r["peer_error"] for r in rs if "peer_error" in r]
        if not pr and not errs:
            continue
        ours = med(r["times"]["total"] for r in pr)
        ptot = med(r["peer"]["total_ms"] for r in pr)
        ratios = [r["peer_len_ratio"] for r in pr]
        out.append(f"{label:<13}{len(pr):>3}{fmt(ours, 2):>9}{fmt(med(r['peer']['dist_ms'] for r in pr), 1):>11}"
                   f"{fmt(med(r['peer']['order_ms'] for r in pr), 1):>11}{fmt(ptot, 1):>11}"
                   f"{(fmt(ptot / ours, 0) + 'x') if ours and ptot else '-':>9}"
                   f"{fmt(med(ratios), 4):>15}{fmt(max(ratios, default=None), 4):>8}"
                   f"{max(r['dist_dev'] for r in pr):>10.1e}")
        for e in sorted(set(errs)):
            out.append(f"  {label}: peer error on {errs.count(e)} mission(s): {e}")
    if peer_versions:
        out.append("peer env: " + ", ".join(f"{k} {v}" for k, v in peer_versions.items()))
    # --- headline ----------------------------------------------------------------------------
    c87 = rows["complex 8/7"]
    big = rows["large"]
    allex = [r["opt_ratio"] for rs in rows.values() for r in rs if "opt_ratio" in r]
    gaps = [r["gap_pct"] for r in big if "gap_pct" in r]
    c87_peer = med(r["peer"]["total_ms"] for r in c87 if "peer" in r)
    out += ["", "Headline",
            f"  complex 8 stops / 7 obstacles: median total {fmt(med(r['times']['total'] for r in c87), 2)} ms "
            f"(peer {fmt(c87_peer, 1)} ms; paper 1800 ms)",
            f"  large 100 stops / 50 obstacles: median total {fmt(med(r['times']['total'] for r in big), 1)} ms, "
            f"max {fmt(max(r['times']['total'] for r in big), 1)} ms",
            f"  exact optimum: {len(allex)} paper-size missions brute-forced, ours/optimum max "
            f"{fmt(max(allex, default=None), 4)}",
            f"  large vs OR-Tools GLS {ORTOOLS_LIMIT_S:g} s: gap median {fmt(med(gaps), 2)} %, max "
            f"{fmt(max(gaps, default=None), 2)} % (negative = ours shorter)",
            f"benchmark wall time: {time.perf_counter() - started:.0f} s; load average at end: {load()}"]
    print("\n" + "\n".join(out))
    if args.json:
        args.json.write_text(json.dumps({"header": lines, "rows": rows, "peer_versions": peer_versions,
                                         "peer_error": peer_error}, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
