"""``results.json``, ``report.md`` and Figures 7-9, from the run records only.

Every number of the report is a function of ``results.json`` (:func:`summarise`), so a test can
recompute it; the records themselves come from the traces (:mod:`umca.experiments.judge`). Rates carry
95 % Wilson intervals, times 95 % bootstrap intervals of the median (seeded, 2000 resamples).
"""

from __future__ import annotations

import csv
import json
import math
import statistics
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from umca.experiments.flight import SITL_FLAVOURS

PAPER = {
    "completion": 0.94,
    "planning_s": 1.8,
    "decision_s": (0.4, 0.9),
    "task_planning_s": (0.3, 0.6),
    "path_planning_s": (0.2, 0.3),
    "replan": {"add_target": 1.00, "add_no_fly_zone": 11 / 12, "set_priority": 0.96},
    "replan_s": 0.6,
    "fixed_dynamic": 0.0,
    "path_basic": 1.04,
    "path_complex": 1.12,
    "commands_basic": (8, 15),
    "commands_complex": (15, 25),
    "tree_depth": (2, 4),
    "tree_nodes": (4, 12),
}
EVENT_KINDS = ("add_target", "add_no_fly_zone", "set_priority")
STRATEGY_ORDER = ("ours", "fixed", "regenerate", "distance")
MODULES = ("world", "decision", "task_planning", "path_planning", "trajectory", "validation")


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a rate k/n (sound at 0 and n, unlike the normal one)."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    d = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, centre - half), min(1.0, centre + half))


def bootstrap_median(values: Iterable[float], seed: int = 0, resamples: int = 2000) -> tuple[float, float, float]:
    """Median and its 95 % percentile-bootstrap interval."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if not len(x):
        return (math.nan, math.nan, math.nan)
    rng = np.random.default_rng(seed)
    medians = np.median(x[rng.integers(0, len(x), (resamples, len(x)))], axis=1)
    return (float(np.median(x)), float(np.percentile(medians, 2.5)), float(np.percentile(medians, 97.5)))


def _rate(records: list[dict[str, Any]], ok: Any) -> dict[str, Any]:
    n = len(records)
    k = sum(1 for r in records if ok(r))
    lo, hi = wilson(k, n)
    return {"k": k, "n": n, "rate": k / n if n else math.nan, "lo": lo, "hi": hi}


def _median(values: Iterable[float]) -> dict[str, float]:
    m, lo, hi = bootstrap_median(list(values))
    return {"median": m, "lo": lo, "hi": hi}


def summarise(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Every figure of the report, from the run records (the campaign runs; speed-up checks apart)."""
    main = [r for r in records if not r.get("tag")]
    strategies = [s for s in STRATEGY_ORDER if any(r["strategy"] == s for r in main)]
    out: dict[str, Any] = {"strategies": strategies, "by_strategy": {}}
    for s in strategies:
        rs = [r for r in main if r["strategy"] == s]
        feasible = [r for r in rs if r["feasible"]]
        events = [e for r in rs for e in r["replans"]]
        entry: dict[str, Any] = {
            "runs": len(rs),
            "completion_feasible": _rate(feasible, lambda r: r["completed"]),
            "completion_all": _rate(rs, lambda r: r["completed"]),
            "by_category": {
                c: _rate([r for r in feasible if r["category"] == c], lambda r: r["completed"])
                for c in ("basic", "complex", "dynamic")
            },
            "runs_with_incursions": _rate(rs, lambda r: bool(r["zone_incursions"])),
            "incursion_samples": sum(sum(r["zone_incursions"].values()) for r in rs),
            "obstacle_incursion_runs": sum(1 for r in rs if r.get("obstacle_incursions")),
            "targets_serviced": _targets(rs),
            "planning_total_ms": _median(r["planning_ms"].get("total") for r in rs if r["planning_ms"]),
            "planning_module_ms": {
                m: _median(r["planning_ms"].get(m) for r in rs if r["planning_ms"]) for m in MODULES
            },
            "replan": {k: _rate([e for e in events if e["type"] == k], lambda e: e["success"]) for k in EVENT_KINDS},
            "replan_solvable": {
                k: _rate([e for e in events if e["type"] == k and e["solvable"]], lambda e: e["success"])
                for k in EVENT_KINDS
            },
            "replan_ms": {
                k: _median(e["ms"] for e in events if e["type"] == k and e["ms"] is not None) for k in EVENT_KINDS
            },
            "replan_ms_all": _median(e["ms"] for e in events if e["ms"] is not None),
            "latency_ms": _median(x for r in rs for x in r["latency_ms"]),
            "path_ratio": {
                c: _median(
                    r["planned_m"] / r["optimum_m"]
                    for r in rs
                    if r["category"] == c and r["optimum_m"] and r["planned_m"]
                )
                for c in ("basic", "complex")
            },
            "flown_ratio": {
                c: _median(
                    r["flown_m"] / r["optimum_m"]
                    for r in rs
                    if r["category"] == c and r["optimum_m"] and r["completed"]
                )
                for c in ("basic", "complex")
            },
            "commands": {c: _spread(r["commands"] for r in rs if r["category"] == c) for c in ("basic", "complex")},
            "tree": {
                c: {
                    "depth": _spread(r["tree"]["depth"] for r in rs if r["category"] == c),
                    "nodes": _spread(r["tree"]["nodes"] for r in rs if r["category"] == c),
                }
                for c in ("basic", "complex", "dynamic")
            },
            "energy_wh": _median(r["energy_wh"] for r in rs if r["energy_wh"] is not None),
            "failures": [{"id": r["id"], "failure": r["failure"]} for r in rs if not r["completed"]],
        }
        out["by_strategy"][s] = entry
    out["distance_vs_optimum"] = {
        c: _median(
            r["distance_sorting_m"] / r["optimum_m"]
            for r in main
            if r["strategy"] == strategies[0] and r["category"] == c and r["optimum_m"] and r["distance_sorting_m"]
        )
        for c in ("basic", "complex")
    }
    out["speedup_check"] = _speedup_check(records)
    out["by_flavour"] = {
        f: _rate([r for r in main if r["flavour"] == f and r["feasible"]], lambda r: r["completed"])
        for f in sorted({r["flavour"] for r in main})
    }
    out["profile"] = _profile(main)
    return out


PHASES = (
    ("broker_start", "broker start (fresh processes only)"),
    ("sim_start", "simulator start, or a fresh vehicle in the running one"),
    ("agent_start_to_takeoff", "agent process start → connected, planned, uploaded, armed, 1 m up"),
    ("takeoff_to_landed", "the flight itself, vehicle time / speed-up"),
    ("after_landing_wait", "last replies and statuses after landing"),
    ("agent_stop", "agent stop (SIGTERM → exit)"),
    ("sim_broker_stop", "simulator and broker stop (fresh processes only)"),
    ("clear_and_end_flight", "retained messages cleared, trace closed"),
    ("judge", "judging from the trace, record written"),
)


def _profile(rs: list[dict[str, Any]]) -> dict[str, Any]:
    """Wall seconds per phase of a flight (one job's view) and CPU seconds per flight, by process."""
    with_phases = [r for r in rs if r.get("phases_s")]
    phases = {
        k: {"mean": float(np.mean(v)), "median": float(np.median(v))}
        for k, _ in PHASES
        if (v := [r["phases_s"][k] for r in with_phases if k in r["phases_s"]])
    }
    cpu = {
        k: float(np.mean(v)) for k in ("agent", "sim") if (v := [r["cpu_s"][k] for r in rs if k in r.get("cpu_s", {})])
    }
    return {
        "flights": len(with_phases),
        "phases_s": phases,
        "flight_wall_s": _median(r["wall_s"] for r in with_phases),
        "flight_wall_mean_s": float(np.mean([r["wall_s"] for r in with_phases])) if with_phases else math.nan,
        "cpu_s": cpu,
    }


def _targets(rs: list[dict[str, Any]]) -> dict[str, int]:
    serviced = sum(len(r["targets_serviced"]) for r in rs)
    return {"serviced": serviced, "of": serviced + sum(len(r["targets_missed"]) for r in rs)}


def _spread(values: Iterable[Any]) -> dict[str, float]:
    x = [v for v in values if v is not None]
    if not x:
        return {"min": math.nan, "median": math.nan, "max": math.nan}
    return {"min": float(min(x)), "median": float(np.median(x)), "max": float(max(x))}


def _speedup_check(records: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The same missions, strategy ours, at the campaign's speed-up and at the check's: pairwise."""
    checks = [r for r in records if r.get("tag")]
    if not checks:
        return None
    base = {
        (r["id"].split("-ours-")[0], r["flavour"]): r for r in records if not r.get("tag") and r["strategy"] == "ours"
    }
    pairs = [(base[key], r) for r in checks if (key := (r["id"].split("-ours-")[0], r["flavour"])) in base]
    if not pairs:
        return None
    a = [p[0] for p in pairs]
    b = [p[1] for p in pairs]
    rel = [abs(y["flown_m"] - x["flown_m"]) / x["flown_m"] for x, y in pairs if x["flown_m"] and y["flown_m"]]
    return {
        "speedups": [a[0]["speedup"], b[0]["speedup"]],
        "missions": len(pairs),
        "completed": [_rate(a, lambda r: r["completed"]), _rate(b, lambda r: r["completed"])],
        "same_verdict": sum(x["completed"] == y["completed"] for x, y in pairs),
        "same_targets": sum(x["targets_serviced"] == y["targets_serviced"] for x, y in pairs),
        "incursion_runs": [sum(bool(r["zone_incursions"]) for r in a), sum(bool(r["zone_incursions"]) for r in b)],
        "flown_rel_diff": _median(rel),
        "flown_rel_diff_max": max(rel) if rel else math.nan,
        "latency_ms": [_median(x for r in a for x in r["latency_ms"]), _median(x for r in b for x in r["latency_ms"])],
        "replan_success": [
            _rate([e for r in a for e in r["replans"]], lambda e: e["success"]),
            _rate([e for r in b for e in r["replans"]], lambda e: e["success"]),
        ],
    }


# --- outputs ----------------------------------------------------------------------------------------


def write_outputs(out: Path, meta: dict[str, Any], records: list[dict[str, Any]]) -> dict[str, Any]:
    results = {"version": 1, "campaign": meta["campaign"], "seed": meta["seed"], "meta": meta, "runs": records}
    (out / "results.json").write_text(json.dumps(results, indent=1))
    if meta["campaign"] == "areas":
        from umca.experiments.areas import draw_area_maps, render_area_markdown, summarise_areas

        areas = summarise_areas(records)
        maps = draw_area_maps(out, records)
        (out / "report.md").write_text(render_area_markdown(meta, records, areas)
                                       + "".join(f"\n![{m}]({m})\n" for m in maps))
        compact = {"version": 1, "campaign": "areas", "seed": meta["seed"], "meta": meta, "summary": areas}
        (out / "summary.json").write_text(json.dumps(_finite(compact), indent=1))
        write_runs_csv(out / "runs.csv", records)
        return areas
    summary = summarise(records)
    (out / "report.md").write_text(render_markdown(meta, records, summary))
    compact = {"version": 1, "campaign": meta["campaign"], "seed": meta["seed"], "meta": meta, "summary": summary}
    (out / "summary.json").write_text(json.dumps(_finite(compact), indent=1))
    write_runs_csv(out / "runs.csv", records)
    from umca.experiments.figures import draw_figures

    draw_figures(out, records, summary, PAPER)
    return summary


RUNS_CSV_COLUMNS = (
    "id", "category", "strategy", "flavour", "speedup", "tag", "feasible", "completed", "targets_serviced",
    "targets_missed", "zone_incursion_samples", "flown_m", "optimum_m", "planned_m", "energy_wh", "commands",
    "replans_ok", "replans", "planning_total_ms", "latency_ms_median", "wall_s", "failure",
)  # fmt: skip


def runs_rows(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One flat row per run: the figures a spreadsheet or a diff between two campaigns wants,
    each taken from the run's record (results.json keeps the rest)."""
    return [
        {
            "id": r["id"],
            "category": r["category"],
            "strategy": r["strategy"],
            "flavour": r["flavour"],
            "speedup": r.get("speedup"),
            "tag": r.get("tag") or "",
            "feasible": int(bool(r["feasible"])),
            "completed": int(bool(r["completed"])),
            "targets_serviced": len(r["targets_serviced"]),
            "targets_missed": len(r.get("targets_missed") or ()),
            "zone_incursion_samples": sum(r["zone_incursions"].values()),
            "flown_m": r["flown_m"],
            "optimum_m": r["optimum_m"],
            "planned_m": r.get("planned_m"),
            "energy_wh": r.get("energy_wh"),
            "commands": r["commands"],
            "replans_ok": sum(bool(e["success"]) for e in r["replans"]),
            "replans": len(r["replans"]),
            "planning_total_ms": (r["planning_ms"] or {}).get("total"),
            "latency_ms_median": statistics.median(r["latency_ms"]) if r["latency_ms"] else None,
            "wall_s": r.get("wall_s"),
            "failure": r["failure"] or "",
        }
        for r in records
    ]


def write_runs_csv(path: Path, records: list[dict[str, Any]]) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=RUNS_CSV_COLUMNS)
        writer.writeheader()
        writer.writerows({k: "" if v is None else v for k, v in row.items()} for row in runs_rows(records))


def _finite(x: Any) -> Any:
    """NaN (no data) as null: strict JSON."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return x


def _pct(r: dict[str, Any]) -> str:
    if not r["n"]:
        return "—"
    return f"{100 * r['rate']:.1f}% ({r['k']}/{r['n']}; 95% CI {100 * r['lo']:.1f}-{100 * r['hi']:.1f})"


def _ms(m: dict[str, float], digits: int = 2) -> str:
    if not math.isfinite(m["median"]):
        return "—"
    return f"{m['median']:.{digits}f} ms [{m['lo']:.{digits}f}, {m['hi']:.{digits}f}]"


def _wh(m: dict[str, float]) -> str:
    return "—" if not math.isfinite(m["median"]) else f"{m['median']:.1f} [{m['lo']:.1f}, {m['hi']:.1f}]"


def _ratio(m: dict[str, float]) -> str:
    return (
        "—"
        if not math.isfinite(m["median"])
        else f"{100 * m['median']:.1f}% [{100 * m['lo']:.1f}, {100 * m['hi']:.1f}]"
    )


def _span(s: dict[str, float]) -> str:
    return "—" if not math.isfinite(s["median"]) else f"{s['min']:.0f}-{s['max']:.0f} (median {s['median']:.0f})"


def _campaign_jobs(meta: dict[str, Any]) -> str:
    own = {str(inv["jobs"]) for inv in meta.get("invocations") or [] if inv["flown"] and not inv.get("check_speedup")}
    return ", ".join(sorted(own)) or str(meta["jobs"])


def _profile_lines(meta: dict[str, Any], p: dict[str, Any], runs: int) -> list[str]:
    if not p["flights"]:
        return []
    lines = [
        "",
        f"## Where the wall time goes ({p['flights']} flights; one job's view, "
        f"{_campaign_jobs(meta)} job(s) in parallel)",
        "",
        "| phase | median s | mean s |",
        "|---|---|---|",
    ]
    for key, label in PHASES:
        if key in p["phases_s"]:
            ph = p["phases_s"][key]
            lines.append(f"| {label} | {ph['median']:.2f} | {ph['mean']:.2f} |")
    lines.append(f"| **one flight, all phases** | {p['flight_wall_s']['median']:.2f} | {p['flight_wall_mean_s']:.2f} |")
    if p["cpu_s"]:
        lines += [
            "",
            "CPU seconds per flight (user + system, mean): "
            + ", ".join(f"{k} {v:.2f}" for k, v in p["cpu_s"].items())
            + ".",
        ]
    invocations = [inv for inv in meta.get("invocations") or [] if inv["flown"]]
    if invocations:
        lines += [
            "",
            "| invocation finished (UTC) | flights flown | wall | wall per flight | CPU s (operator + children) "
            "| jobs | speed-up | load average at the end |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for inv in invocations:
            per = inv["wall_s"] / inv["flown"] if inv["flown"] else math.nan
            cpu = inv.get("cpu_s") or {}
            check = f" (+ check at {inv['check_speedup']:g}x)" if inv.get("check_speedup") else ""
            lines.append(
                f"| {inv['finished_utc']} | {inv['flown']} | {inv['wall_s'] / 60:.1f} min | "
                f"{per:.2f} s | {cpu.get('self', 0) + cpu.get('children', 0):.0f} | {inv['jobs']} | "
                f"{inv['speedup']:g}x{check} | {', '.join(f'{x:g}' for x in inv['load_avg_at_end'])} |"
            )
    return lines


def _wall(meta: dict[str, Any]) -> str:
    # The campaign's own invocations; a speed-up check flown afterwards is listed in the profile section.
    flown = [inv for inv in meta.get("invocations") or [] if inv["flown"] and not inv.get("check_speedup")]
    if not flown:
        return f"wall time of this invocation {meta['wall_s_this_invocation'] / 60:.1f} min with {meta['jobs']} job(s)"
    n = sum(inv["flown"] for inv in flown)
    wall = sum(inv["wall_s"] for inv in flown)
    return (
        f"{n} flights flown in {wall / 60:.1f} min of wall time over {len(flown)} invocation(s) "
        f"({wall / n:.2f} s per flight) with {', '.join(sorted({str(inv['jobs']) for inv in flown}))} job(s)"
    )


def _speedups(meta: dict[str, Any]) -> str:
    per = meta.get("flavour_speedups") or {}
    other = {f: x for f, x in per.items() if x != meta["speedup"]}
    return f"{meta['speedup']:g}" + "".join(f" ({f} at {x:g})" for f, x in other.items())


def _reuse(meta: dict[str, Any]) -> str:
    if meta.get("reuse") is None:
        return ""
    sitl = [f for f in meta.get("flavours", []) if f in SITL_FLAVOURS]
    if sitl:
        return (", one broker per job, a fresh real SITL for every flight (" + ", ".join(sitl) + ": judged "
                "from the SITL's ground-station link, targets where the track came within 5 m)")
    if meta["reuse"]:
        return ", one broker and one simulator per job kept from flight to flight (a fresh vehicle each flight)"
    return ", a new broker and simulator for every flight"


def _disturbances(meta: dict[str, Any]) -> str:
    d = meta["disturbances"]
    simulated = (f"wind {d['wind_m_s']} m/s from {d['wind_from_deg']}°, gusts {d['gusts_m_s']} m/s, "
                 f"GPS noise {d['gps_noise_m']} m")
    if all(f in SITL_FLAVOURS for f in meta.get("flavours", [])):
        return "Disturbances: the SITL's own (its estimator's noise; no wind)"
    if any(f in SITL_FLAVOURS for f in meta.get("flavours", [])):
        return f"Disturbances: {simulated} for the built-in simulator, the SITL's own for a real SITL"
    return f"Disturbances: {simulated}"


def _judged_from(meta: dict[str, Any]) -> str:
    if all(f in SITL_FLAVOURS for f in meta.get("flavours", [])):
        return "the SITL's ground-station link (its position, landed state and mission state)"
    return "the simulator's trace"


def render_markdown(meta: dict[str, Any], records: list[dict[str, Any]], s: dict[str, Any]) -> str:
    strategies = s["strategies"]
    by = s["by_strategy"]
    head = "| | " + " | ".join(strategies) + " | paper |"
    rule = "|---" * (len(strategies) + 2) + "|"
    lines = [
        f"# UMCA evaluation: campaign `{meta['campaign']}`, seed {meta['seed']}",
        "",
        f"{len([r for r in records if not r.get('tag')])} flown runs ({meta['runs_requested']} missions x "
        f"{', '.join(strategies)} x {', '.join(meta['flavours'])}) at speed-up {_speedups(meta)}; "
        f"{_wall(meta)}{_reuse(meta)}. {_disturbances(meta)}; the agent "
        "pinned to one core at nice 10 (its threads too: the affinity is set before exec). "
        f"Every verdict is from {_judged_from(meta)}; planning times and "
        "latencies are the agent's own clock and the operator's. Intervals: 95 % Wilson (rates), 95 % bootstrap "
        "of the median (times, ratios).",
        "",
        "## Table A — mission completion (paper: 94 %, 47/50)",
        "",
        head,
        rule,
    ]
    lines.append(
        "| completed, feasible missions | "
        + " | ".join(_pct(by[x]["completion_feasible"]) for x in strategies)
        + " | 94% (47/50) |"
    )
    lines.append(
        "| completed, all missions | " + " | ".join(_pct(by[x]["completion_all"]) for x in strategies) + " | — |"
    )
    for c in ("basic", "complex", "dynamic"):
        lines.append(f"| — {c} | " + " | ".join(_pct(by[x]["by_category"][c]) for x in strategies) + " | — |")
    lines.append(
        "| runs with a zone incursion | "
        + " | ".join(_pct(by[x]["runs_with_incursions"]) for x in strategies)
        + " | not measured |"
    )
    lines.append(
        "| targets serviced | "
        + " | ".join(f"{by[x]['targets_serviced']['serviced']}/{by[x]['targets_serviced']['of']}" for x in strategies)
        + " | — |"
    )
    lines.append(
        "| energy per mission (Wh, median; from the trace's battery) | "
        + " | ".join(_wh(by[x]["energy_wh"]) for x in strategies)
        + " | — |"
    )
    if len(s["by_flavour"]) > 1:
        lines.append(
            "| completed, feasible, by flavour (all strategies) | "
            + "; ".join(f"{f}: {_pct(r)}" for f, r in s["by_flavour"].items())
            + " |" * len(strategies)
            + " — |"
        )
    lines += [
        "",
        "## Table B — planning time of the initial plan, per module (paper: 1.8 s in all)",
        "",
        head,
        rule,
        "| whole chain | " + " | ".join(_ms(by[x]["planning_total_ms"]) for x in strategies) + " | 1800 ms |",
    ]
    paper_mod = {"decision": "400-900 ms", "task_planning": "300-600 ms", "path_planning": "200-300 ms"}
    for m in MODULES:
        lines.append(
            f"| {m} | "
            + " | ".join(_ms(by[x]["planning_module_ms"][m]) for x in strategies)
            + f" | {paper_mod.get(m, '—')} |"
        )
    o = strategies[0]
    lines += [
        "",
        f"## Table C — goal trees and MAVLink commands ({o})",
        "",
        "| category | tree depth | tree nodes | mission items | paper |",
        "|---|---|---|---|---|",
    ]
    paper_tree = {
        "basic": "2-3 levels, 4-7 nodes, 8-15 commands",
        "complex": "3-4 levels, 8-12 nodes, 15-25 commands",
        "dynamic": "—",
    }
    for c in ("basic", "complex", "dynamic"):
        t = by[o]["tree"][c]
        cmd = by[o]["commands"].get(c)
        lines.append(
            f"| {c} | {_span(t['depth'])} | {_span(t['nodes'])} | {_span(cmd) if cmd else '—'} | {paper_tree[c]} |"
        )
    lines += ["", "## Table D — in-flight replanning, judged from the trace (paper: 100 / 92 / 96 %)", "", head, rule]
    paper_ev = {"add_target": "100% (10/10)", "add_no_fly_zone": "92% (11/12)", "set_priority": "96% (of 10)"}
    for k in EVENT_KINDS:
        lines.append(
            f"| {k}: success | " + " | ".join(_pct(by[x]["replan"][k]) for x in strategies) + f" | {paper_ev[k]} |"
        )
    lines.append(
        "| add_no_fly_zone, solvable only | "
        + " | ".join(_pct(by[x]["replan_solvable"]["add_no_fly_zone"]) for x in strategies)
        + " | — |"
    )
    for k in EVENT_KINDS:
        lines.append(
            f"| {k}: replanning compute | "
            + " | ".join(_ms(by[x]["replan_ms"][k]) for x in strategies)
            + " | 500-800 ms |"
        )
    lines.append(
        "| event → mission accepted (operator's clock) | "
        + " | ".join(_ms(by[x]["latency_ms"], 0) for x in strategies)
        + " | — |"
    )
    if "regenerate" in by and "ours" in by:
        a, b = by["ours"]["replan_ms_all"]["median"], by["regenerate"]["replan_ms_all"]["median"]
        if math.isfinite(a) and math.isfinite(b) and b > 0:
            lines += [
                "",
                f"Incremental vs full regeneration (median replanning compute, all events): {a:.2f} ms vs "
                f"{b:.2f} ms, {100 * (1 - a / b):.0f}% less (paper: 0.6 s vs 1.8 s, 67% less).",
            ]
    lines += [
        "",
        "## Table E — path length against the exact optimum (paper: 104 % without, 112 % with obstacles)",
        "",
        "| | " + " | ".join(f"{x} planned" for x in strategies) + " | ours flown | paper |",
        "|---" * (len(strategies) + 3) + "|",
    ]
    for c, paper in (("basic", "104%"), ("complex", "112%")):
        lines.append(
            f"| {c} | "
            + " | ".join(_ratio(by[x]["path_ratio"][c]) for x in strategies)
            + f" | {_ratio(by[o]['flown_ratio'][c])} | {paper} |"
        )
    lines += [
        "",
        "Planned = the agent's initial route (its plan report) / the exact optimum of the same mission "
        "(Held-Karp over every order the constraints admit, on the obstacle-aware distances); flown = the "
        "airborne track's length in the trace / that optimum (completed runs; includes climb-out, "
        "wind and GPS-noise corrections). Distance sorting alone on the same missions, computed: "
        + ", ".join(f"{c} {_ratio(s['distance_vs_optimum'][c])}" for c in ("basic", "complex"))
        + ".",
    ]
    check = s.get("speedup_check")
    if check:
        x0, x1 = check["speedups"]
        lines += [
            "",
            f"## Do results depend on the speed-up? The same {check['missions']} missions (ours) at "
            f"{x0:g}x and {x1:g}x",
            "",
            f"| | {x0:g}x | {x1:g}x |",
            "|---|---|---|",
            f"| completed | {_pct(check['completed'][0])} | {_pct(check['completed'][1])} |",
            f"| runs with a zone incursion | {check['incursion_runs'][0]} | {check['incursion_runs'][1]} |",
            f"| replanning success | {_pct(check['replan_success'][0])} | {_pct(check['replan_success'][1])} |",
            f"| event → mission accepted, wall (median) | {_ms(check['latency_ms'][0], 0)} | "
            f"{_ms(check['latency_ms'][1], 0)} |",
            f"| ... in vehicle time (x speed-up) | {check['latency_ms'][0]['median'] * x0 / 1e3:.1f} s | "
            f"{check['latency_ms'][1]['median'] * x1 / 1e3:.1f} s |",
            "",
            f"Same verdict in {check['same_verdict']}/{check['missions']} missions, the same targets "
            f"serviced in {check['same_targets']}/{check['missions']}; flown length differs by "
            f"{_ratio(check['flown_rel_diff'])} (median, max {100 * check['flown_rel_diff_max']:.2f}%). What does "
            "change with the speed-up is time on the vehicle's clock for whatever the agent does in wall time: "
            "the vehicle flies on for the event → accepted latency times the speed-up before its new mission "
            "is in, and it sees telemetry at most 25 times a wall second (the simulator's cap), i.e. every "
            f"{x0 / 25:.1f} s and {x1 / 25:.1f} s of vehicle time.",
        ]
    lines += _profile_lines(meta, s["profile"], len([r for r in records if not r.get("tag")]))
    lines += ["", "## Every run not completed, named", ""]
    for x in strategies:
        fails = by[x]["failures"]
        lines.append(f"**{x}** ({len(fails)}):" if fails else f"**{x}**: none.")
        lines += [f"- `{f['id']}`: {f['failure']}" for f in fails]
        lines.append("")
    lines += ["![Figure 7](fig7.png)", "", "![Figure 8](fig8.png)", "", "![Figure 9](fig9.png)", ""]
    return "\n".join(lines)
