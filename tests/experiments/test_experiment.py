"""``umca experiment`` end to end on a tiny campaign, and its numbers recomputed from the files.

The recomputation is independent of :mod:`umca.experiments.judge`: it reads the trace with plain code
(mission complete, landed at home, task actions near the targets, zone samples, track length)
and checks every run record and the report's completion and replanning rates against it.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import shapely
import yaml

from umca.experiments.report import summarise, wilson
from umca.modules.geodesy import LocalFrame
from umca.modules.mission import GeoPoint
from umca.sitl_scripts.broker import find_mosquitto

pytestmark = [pytest.mark.e2e, pytest.mark.skipif(find_mosquitto() is None, reason="needs mosquitto")]

ARGS = [
    "--campaign",
    "paper",
    "--runs",
    "5",
    "--missions",
    "basic-0000,dynamic-0000",
    "--strategies",
    "ours,fixed",
    "--jobs",
    "2",
    "--speedup",
    "15",  # not 30: see test_cluster.py (a stalled upload at 30x on a loaded CI machine, PX4 turning back)
    "--flavour",
    "px4",
]
KIND = {"photo": "photo", "video": "video", "drop": "drop", "inspect": "roi"}


def _experiment(out: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "umca.agent.cli", "experiment", *ARGS, "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=480,
    )


def _recheck(out: Path, run: dict) -> None:
    mission = yaml.safe_load((out / run["mission_file"]).read_text())
    events = [json.loads(line) for line in (out / run["events_file"]).read_text().splitlines()]
    trace = [json.loads(line) for line in (out / run["trace_file"]).read_text().splitlines()]
    o = mission["origin"]
    frame = LocalFrame(GeoPoint(o["lat"], o["lon"], o["alt"]))
    targets = mission["targets"] + [e["payload"]["target"] for e in events if e["payload"]["type"] == "add_target"]
    actions = []  # (kind, where the vehicle was, where the action pointed)
    here = None
    for e in trace:
        if "lat" in e:
            here = frame.to_local(e["lat"], e["lon"])
        if e["ev"] == "roi" and e.get("roi") and here is not None:
            actions.append(("roi", here, frame.to_local(e["roi"][0], e["roi"][1])))
        elif e["ev"] in ("photo", "drop") or (e["ev"] == "video" and e.get("state") == "start"):
            actions.append((e["ev"], here, here))
    serviced = sorted(
        t["id"]
        for t in targets
        if any(
            k == KIND[t["task"]] and math.dist(p, t["at"]) <= 5.0 and math.dist(q, t["at"]) <= 5.0
            for k, p, q in actions
        )
    )
    assert serviced == run["targets_serviced"], run["id"]
    landed = [e for e in trace if e["ev"] == "landed"]
    at_home = bool(landed) and math.dist(frame.to_local(landed[-1]["lat"], landed[-1]["lon"]), mission["home"]) <= 5
    complete = any(e["ev"] == "mission_complete" for e in trace)
    track = [e for e in trace if e["ev"] == "track" and e["alt"] > 1.0]
    xy = [frame.to_local(e["lat"], e["lon"]) for e in track]
    flown = sum(math.dist(a, b) for a, b in itertools.pairwise(xy))
    assert flown == pytest.approx(run["flown_m"], abs=0.05)
    zones = {}
    sent = {r["event"]: r["sent_t_s"] for r in run["replans"]}
    takeoff = next(e["t"] for e in trace if e["ev"] == "track" and e["armed"] and e["alt"] > 1.0)
    for e in events:
        if e["payload"]["type"] == "add_no_fly_zone" and sent.get(e["payload"]["id"]) is not None:
            zone = shapely.Polygon(e["payload"]["zone"]["polygon"]).buffer(mission["safety_margin"] - 1.0)
            since = takeoff + sent[e["payload"]["id"]]
            hits = sum(
                1 for ev, p in zip(track, xy, strict=True) if ev["t"] >= since - 0.5 and zone.contains(shapely.Point(p))
            )
            if hits:
                zones[e["payload"]["zone"]["id"]] = hits
    assert set(zones) == set(run["zone_incursions"]), run["id"]
    expected = complete and at_home and len(serviced) == len(targets) and not zones
    if run["completed"]:
        assert expected, run["id"]
    else:
        assert run["failure"], run["id"]


@pytest.mark.timeout(600)
def test_tiny_campaign_end_to_end_and_recomputed(tmp_path: Path) -> None:
    out = tmp_path / "exp"
    done = _experiment(out)
    assert done.returncode == 0, done.stderr[-2000:]
    results = json.loads((out / "results.json").read_text())
    assert results["version"] == 1 and results["campaign"] == "paper" and results["seed"] == 1
    runs = results["runs"]
    assert {r["id"] for r in runs} == {
        f"{m}-{s}-px4" for m in ("basic-0000", "dynamic-0000") for s in ("ours", "fixed")
    }
    for run in runs:
        for key in (
            "id",
            "category",
            "strategy",
            "flavour",
            "seed",
            "mission_file",
            "events_file",
            "trace_file",
            "completed",
            "failure",
            "planning_ms",
            "tree",
            "commands",
            "replans",
            "flown_m",
            "optimum_m",
            "targets_serviced",
            "zone_incursions",
            "latency_ms",
        ):
            assert key in run, key
        _recheck(out, run)
    by_id = {r["id"]: r for r in runs}
    ours = by_id["dynamic-0000-ours-px4"]
    assert ours["completed"] and not ours["zone_incursions"] and ours["replans"]
    assert all(e["success"] for e in ours["replans"]), ours["replans"]
    fixed = by_id["dynamic-0000-fixed-px4"]
    assert not fixed["completed"] and all(e["result"] == "rejected" for e in fixed["replans"])
    assert fixed["failure"]  # named: which target, which zone
    # The report's figures are a function of results.json.
    summary = summarise(runs)
    report = (out / "report.md").read_text()
    for strategy in ("ours", "fixed"):
        rs = [r for r in runs if r["strategy"] == strategy and r["feasible"]]
        k = sum(r["completed"] for r in rs)
        lo, hi = wilson(k, len(rs))
        assert summary["by_strategy"][strategy]["completion_feasible"]["k"] == k
        assert f"({k}/{len(rs)}; 95% CI {100 * lo:.1f}-{100 * hi:.1f})" in report
    for name in ("fig7.png", "fig8.png", "fig9.png"):
        assert (out / name).stat().st_size > 10_000
    # runs.csv: one row per run, its figures those of the run's record.
    with (out / "runs.csv").open(newline="") as f:
        rows = {row["id"]: row for row in csv.DictReader(f)}
    assert set(rows) == set(by_id)
    for rid, row in rows.items():
        run = by_id[rid]
        assert (row["strategy"], row["category"]) == (run["strategy"], run["category"])
        assert int(row["completed"]) == run["completed"] and row["failure"] == (run["failure"] or "")
        assert int(row["targets_serviced"]) == len(run["targets_serviced"])
        assert int(row["zone_incursion_samples"]) == sum(run["zone_incursions"].values())
        assert float(row["flown_m"]) == run["flown_m"] and int(row["replans"]) == len(run["replans"])
    # Resume: a second invocation flies nothing and keeps the records.
    stamps = {p.name: p.stat().st_mtime for p in (out / "runs").iterdir()}
    again = _experiment(out)
    assert again.returncode == 0, again.stderr[-2000:]
    assert {p.name: p.stat().st_mtime for p in (out / "runs").iterdir()} == stamps


def test_report_only_on_a_directory_without_runs_is_one_line(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "umca.agent.cli", "experiment", "--campaign", "paper", "--report-only",
         "--out", str(tmp_path / "nothing")], capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.strip().splitlines()[-1].startswith("umca experiment: --report-only: no finished run")
