"""The campaign runner: every (mission, strategy, flavour) flown, judged, and kept for resume.

Layout of ``DIR``: ``missions/ID.yaml`` (the mission as given to the agent), ``events/ID.jsonl``
(the events sent: ``t_s`` since take-off, the payload, and the vehicle time they went out),
``traces/RUN.jsonl`` (the simulator's trace), ``runs/RUN.json`` (one run's record, written last:
a run with a record is finished and is not flown again), ``logs/RUN/`` (the agent's log and
config), then ``results.json``, ``report.md`` and the figures.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from umca.experiments.campaign import MissionCase
from umca.experiments.flight import Disturbances, FlightLog, Station, fly
from umca.experiments.judge import KnownZone, event_success, judge
from umca.modules.mission_schema import mission_to_dict
from umca.sitl_scripts.sim.trace import read_trace

BUDGET_FACTOR = 2.5  # a flight may take this many times the estimated flight time (vehicle seconds) ...
BUDGET_MIN_S = 400.0  # ... and at least this long


@dataclass(frozen=True, slots=True)
class RunPlan:
    case: MissionCase
    strategy: str
    flavour: str
    speedup: float
    tag: str = ""  # "" for the campaign itself, "x40" etc. for the speed-up check

    @property
    def id(self) -> str:
        suffix = f"@{self.tag}" if self.tag else ""
        return f"{self.case.id}-{self.strategy}-{self.flavour}{suffix}"

    @property
    def seed(self) -> int:
        return self.case.seed % 2**31


def write_inputs(out: Path, cases: list[MissionCase]) -> None:
    """Missions and events files (rewritten each time: they are a function of the campaign seed)."""
    (out / "missions").mkdir(parents=True, exist_ok=True)
    (out / "events").mkdir(parents=True, exist_ok=True)
    for case in cases:
        (out / mission_path(case)).write_text(yaml.safe_dump(mission_to_dict(case.spec), sort_keys=False))
        lines = [
            json.dumps({"t_s": e.t_s, "payload": e.payload, "solvable": e.solvable, "note": e.note})
            for e in case.events
        ]
        (out / events_path(case)).write_text("".join(line + "\n" for line in lines))


def mission_path(case: MissionCase) -> str:
    return f"missions/{case.id}.yaml"


def events_path(case: MissionCase) -> str:
    return f"events/{case.id}.jsonl"


def finished(out: Path, run: RunPlan) -> dict[str, Any] | None:
    path = out / "runs" / f"{run.id}.json"
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except ValueError:
        return None


async def run_all(
    out: Path, runs: list[RunPlan], jobs: int, disturbances: Disturbances, *, reuse: bool = True
) -> list[dict[str, Any]]:
    """Fly what is not finished yet, ``jobs`` at a time, with a progress line on stderr.

    Each job has its own :class:`Station` (broker and simulator kept from flight to flight, unless
    ``reuse`` is False) and its own core for the agent."""
    (out / "runs").mkdir(parents=True, exist_ok=True)
    done = {r.id: rec for r in runs if (rec := finished(out, r)) is not None}
    # Grouped by simulator (flavour, speed-up) so that a job's simulator is reused as long as it can be.
    todo = sorted((r for r in runs if r.id not in done), key=lambda r: (r.flavour, r.speedup))
    progress = Progress(len(runs), len(done))
    cores = sorted(os.sched_getaffinity(0))
    async with contextlib.AsyncExitStack() as stack:
        slots: asyncio.Queue[tuple[int, Station]] = asyncio.Queue()
        for k in range(min(jobs, max(len(todo), 1))):
            station = await stack.enter_async_context(Station(disturbances, f"j{k}", reuse=reuse))
            slots.put_nowait((cores[k % len(cores)], station))

        async def one(run: RunPlan) -> None:
            core, station = await slots.get()
            try:
                record = await fly_and_judge(out, run, station, core)
            except Exception as exc:  # one broken run must not end the campaign: it stays unfinished
                sys.stderr.write(f"\numca experiment: {run.id} not finished ({exc!r}); a re-run flies it again\n")
                return
            finally:
                slots.put_nowait((core, station))
            done[run.id] = record
            progress.step(record)

        await asyncio.gather(*(one(r) for r in todo))
    progress.close()
    return [done[r.id] for r in runs if r.id in done]


class Progress:
    """``[=====>    ] 12/50 runs, 2 failed, 14.2 s/run, ETA 9 min`` on one stderr line."""

    def __init__(self, total: int, already: int) -> None:
        self.total, self.count, self.fresh, self.failed = total, already, 0, 0
        self.t0 = time.monotonic()
        self.show()

    def step(self, record: dict[str, Any]) -> None:
        self.count += 1
        self.fresh += 1
        self.failed += not record["completed"]
        self.show(record["id"])

    def show(self, last: str = "") -> None:
        width = 30
        fill = int(width * self.count / max(self.total, 1))
        elapsed = time.monotonic() - self.t0
        rate = elapsed / self.fresh if self.fresh else 0.0
        eta = rate * (self.total - self.count)
        eta_text = f"ETA {eta / 60:.1f} min" if self.fresh else "ETA ?"
        sys.stderr.write(
            f"\r[{'=' * fill}{' ' * (width - fill)}] {self.count}/{self.total} runs, "
            f"{self.failed} not completed, {rate:.1f} s/run, {eta_text}  {last[:40]:<40}"
        )
        sys.stderr.flush()

    def close(self) -> None:
        sys.stderr.write("\n")


async def fly_and_judge(out: Path, run: RunPlan, station: Station, core: int | None) -> dict[str, Any]:
    case = run.case
    trace_rel = f"traces/{run.id}.jsonl"
    (out / "traces").mkdir(exist_ok=True)
    (out / "runs").mkdir(exist_ok=True)
    events = [{"t_s": e.t_s, "payload": e.payload} for e in case.events]
    estimated = float(case.notes.get("estimated_flight_s", 0.0)) or _estimate_s(case)
    log = await fly(
        station=station,
        directory=out / "logs" / run.id,
        mission_file=(out / mission_path(case)).resolve(),
        trace_file=out / trace_rel,
        events=events,
        strategy=run.strategy,
        flavour=run.flavour,
        speedup=run.speedup,
        seed=run.seed,
        core=core,
        flight_budget_s=max(BUDGET_MIN_S, BUDGET_FACTOR * estimated),
    )
    t = time.monotonic()
    trace = read_trace(str(out / trace_rel)) if (out / trace_rel).exists() else []
    record = build_record(run, case, trace, log, trace_rel)
    record["phases_s"]["judge"] = round(time.monotonic() - t, 3)
    path = out / "runs" / f"{run.id}.json"
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(record, indent=1))
    tmp.replace(path)
    return record


def _estimate_s(case: MissionCase) -> float:
    return (case.optimum_m or 2000.0) / case.spec.cruise_speed_m_s + 60.0


def build_record(
    run: RunPlan, case: MissionCase, trace: list[dict[str, Any]], log: FlightLog, trace_rel: str
) -> dict[str, Any]:
    """The run's entry of ``results.json``: the verdict from the trace, the timings from the agent."""
    sent = {s["id"]: s for s in log.sent}
    zones = [KnownZone(z.id, z.polygon, float("-inf")) for z in case.spec.no_fly_zones]
    added = []
    for e in case.events:
        if e.type == "add_no_fly_zone" and e.id in sent:
            zones.append(
                KnownZone(
                    e.payload["zone"]["id"],
                    tuple(tuple(p) for p in e.payload["zone"]["polygon"]),
                    sent[e.id]["vehicle_t"],
                )
            )
        if e.type == "add_target":
            added.append(e.payload["target"])
    verdict = judge(trace, case.spec, zones, added, run.flavour)
    failure = verdict.failure
    if log.timed_out:
        failure = f"{log.timed_out}; {failure}" if failure else log.timed_out
    if not case.feasible and failure:
        failure = f"infeasible mission ({case.infeasible_why}): {failure}"
    initial = next((r for r in log.replans if r.get("reason") == "start_mission"), None)
    by_event = {r.get("event_id"): r for r in log.replans if r.get("event_id")}
    replans = []
    for e in case.events:
        ok, why = event_success(e.payload, sent.get(e.id, {}).get("vehicle_t"), verdict, e.solvable)
        reply = log.replies.get(e.id, {})
        latency = (reply["_wall"] - sent[e.id]["wall"]) * 1e3 if reply and e.id in sent else None
        rec = by_event.get(e.id, {})
        replans.append(
            {
                "event": e.id,
                "type": e.type,
                "success": ok,
                "why": why or None,
                "solvable": e.solvable,
                "ms": rec.get("planned_ms"),
                "stage_ms": rec.get("stage_ms"),
                "result": reply.get("result"),
                "reason": reply.get("reason"),
                "latency_ms": None if latency is None else round(latency, 1),
                "sent_t_s": None
                if e.id not in sent or log.takeoff_t is None
                else round(sent[e.id]["vehicle_t"] - log.takeoff_t, 2),
            }
        )
    plan0 = log.plans[0] if log.plans else {}
    return {
        "id": run.id,
        "category": case.category,
        "strategy": run.strategy,
        "flavour": run.flavour,
        "seed": run.seed,
        "speedup": run.speedup,
        "tag": run.tag,
        "mission_file": mission_path(case),
        "events_file": events_path(case),
        "trace_file": trace_rel,
        "feasible": case.feasible,
        "completed": verdict.completed,
        "failure": failure,
        "planning_ms": {k: v for k, v in (initial or {}).get("stage_ms", {}).items()},
        "tree": {"depth": plan0.get("tree_levels"), "nodes": plan0.get("tree_nodes")},
        # the vehicle's count where the trace has it (the simulator's), else the agent's plan (a SITL's link)
        "commands": verdict.commands if verdict.commands is not None else plan0.get("items"),
        "replans": replans,
        "flown_m": round(verdict.flown_m, 2),
        "optimum_m": case.optimum_m,
        "distance_sorting_m": case.distance_m,
        "planned_m": plan0.get("distance_m"),
        "targets_serviced": sorted(verdict.serviced),
        "coverage": {a: round(v, 5) for a, v in verdict.coverage.items()},
        "targets_missed": verdict.missed,
        "zone_incursions": verdict.incursions,
        "obstacle_incursions": verdict.obstacle_incursions,
        "closest_obstacle_m": None if verdict.closest_obstacle_m is None else round(verdict.closest_obstacle_m, 2),
        "latency_ms": [r["latency_ms"] for r in replans if r["latency_ms"] is not None],
        "energy_wh": None if verdict.energy_wh is None else round(verdict.energy_wh, 3),
        "energy_reported_wh": None if log.energy_reported_wh is None else round(log.energy_reported_wh, 2),
        "wall_s": round(log.wall_s, 1),
        "phases_s": dict(log.phases_s),
        "cpu_s": dict(log.cpu_s),
        "vehicle_id": log.vehicle_id,
        "agent_exit": log.agent_exit,
    }
