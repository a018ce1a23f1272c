"""One broker and one simulator per job, reused flight after flight: nothing leaks between flights.

A dynamic mission (events, replans, retained statuses) is flown first, then a basic one through the
same :class:`Station`; the second flight must look exactly like a flight through fresh processes:
its own trace from a fresh vehicle, its own topics, no retained message left on the broker, the
same verdict as the same mission flown through a new broker and simulator. Also: energy judged
from the trace, and ``--flavour both`` really flying the ArduPilot flavour.
"""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from umca.agent.mission_io import load_domain
from umca.experiments.campaign import build_campaign
from umca.experiments.flight import Disturbances, Station
from umca.experiments.judge import _energy_wh
from umca.experiments.runner import RunPlan, fly_and_judge, write_inputs
from umca.sitl_scripts.broker import find_mosquitto
from umca.sitl_scripts.sim.trace import read_trace

pytestmark = [pytest.mark.e2e, pytest.mark.skipif(find_mosquitto() is None, reason="needs mosquitto")]

SPEEDUP = 60.0


async def _retained(station: Station) -> list[str]:
    """Every retained message on the station's broker (a fresh subscriber to everything)."""
    import aiomqtt

    assert station.broker is not None
    found: list[str] = []
    async with aiomqtt.Client(station.broker.host, port=station.broker.port, identifier="probe") as client:
        await client.subscribe("#", qos=1)
        await client.publish("probe/marker", b"x", qos=1)
        async with asyncio.timeout(5):
            async for message in client.messages:
                if str(message.topic) == "probe/marker":
                    break
                if message.retain and message.payload:
                    found.append(str(message.topic))
    return found


def _fresh_start(trace: list[dict], seed: int) -> None:
    """The trace of one flight from a vehicle just booted: one start, clock from 0, on the ground at
    home with a full battery, nothing before the start."""
    assert trace[0]["ev"] == "start" and trace[0]["t"] == 0.0 and trace[0]["seed"] == seed
    assert sum(e["ev"] == "start" for e in trace) == 1
    assert sum(e["ev"] == "end" for e in trace) == 1 and trace[-1]["ev"] == "end"
    times = [e["t"] for e in trace]
    assert times == sorted(times)
    first = next(e for e in trace if e["ev"] == "track")
    assert not first["armed"] and first["alt"] == 0.0 and math.hypot(first["x"], first["y"]) < 1e-6
    assert first["battery_wh"] == trace[0]["battery_wh"]
    uploads = [e for e in trace if e["ev"] == "upload" and e.get("mission_type") == 0]
    assert uploads and uploads[0]["t"] > 0.0


def test_flights_through_a_reused_station_are_independent(tmp_path: Path) -> None:
    cases = {c.id: c for c in build_campaign(50, 1, load_domain())}
    dynamic, basic = cases["dynamic-0000"], cases["basic-0001"]
    write_inputs(tmp_path, [dynamic, basic])

    async def main() -> tuple[list[dict], list[list[str]], dict]:
        records, leftovers = [], []
        async with Station(Disturbances(), "t", reuse=True) as station:
            for case in (dynamic, basic):
                records.append(await fly_and_judge(tmp_path, RunPlan(case, "ours", "px4", SPEEDUP), station, None))
                leftovers.append(await _retained(station))
            sims = {station.sim.process.pid} if station.sim else set()
        assert len(sims) == 1
        async with Station(Disturbances(), "fresh", reuse=False) as fresh:
            alone = await fly_and_judge(tmp_path, RunPlan(basic, "ours", "px4", SPEEDUP, "fresh"), fresh, None)
        return records, leftovers, alone

    (first, second), leftovers, alone = asyncio.run(main())
    # The first flight left retained statuses; they were cleared, and the second flight's were too.
    assert leftovers == [[], []]
    assert first["vehicle_id"] != second["vehicle_id"]
    assert first["completed"] and first["replans"] and all(e["success"] for e in first["replans"])
    # The second flight: a fresh vehicle, its own trace, nothing of the first flight's events or plans.
    trace = read_trace(str(tmp_path / second["trace_file"]))
    _fresh_start(trace, second["seed"])
    _fresh_start(read_trace(str(tmp_path / first["trace_file"])), first["seed"])
    assert not any(e["ev"] == "fence_loaded" and e["zones"] for e in trace)  # the first flight's zones
    assert second["replans"] == [] and second["latency_ms"] == []
    agent_config = json.loads((tmp_path / "logs" / second["id"] / "agent.json").read_text())
    assert agent_config["vehicle"]["id"] == second["vehicle_id"]
    # ... and judged as the same mission flown through new processes.
    assert second["completed"] and alone["completed"]
    assert second["targets_serviced"] == alone["targets_serviced"]
    assert second["commands"] == alone["commands"]
    assert second["zone_incursions"] == alone["zone_incursions"] == {}
    assert second["flown_m"] == pytest.approx(alone["flown_m"], rel=0.03)
    assert second["energy_wh"] == pytest.approx(alone["energy_wh"], rel=0.05)
    # Energy from the trace agrees with what the vehicle itself reported (BATTERY_STATUS, 1 hJ steps).
    for record in (first, second, alone):
        assert record["energy_wh"] > 1.0
        assert record["energy_wh"] == pytest.approx(record["energy_reported_wh"], abs=0.2)


def test_a_run_flown_again_in_the_same_directory_starts_clean(tmp_path: Path) -> None:
    # As when a campaign resumes after an interrupted flight, or a run's result was removed: the
    # agent's state store and plan log of the earlier flight must not carry over.
    case = next(c for c in build_campaign(50, 1, load_domain()) if c.id == "basic-0001")
    write_inputs(tmp_path, [case])

    async def twice() -> list[dict]:
        async with Station(Disturbances(), "t", reuse=True) as station:
            return [await fly_and_judge(tmp_path, RunPlan(case, "ours", "px4", SPEEDUP), station, None)
                    for _ in range(2)]

    first, again = asyncio.run(twice())
    assert first["completed"] and again["completed"], again["failure"]
    plans = (tmp_path / "logs" / again["id"] / "plans.jsonl").read_text().splitlines()
    assert plans and all(json.loads(line)["plan"]["plan"]["generation"] == 1 for line in plans)


def test_energy_is_the_battery_drawn_over_the_trace() -> None:
    track = [{"ev": "track", "battery_wh": b} for b in (80.0, 80.0, 79.5, 71.25, 71.25)]
    assert _energy_wh(track) == pytest.approx(8.75)
    assert _energy_wh([{"ev": "track"}, {"ev": "track"}]) is None  # a trace from before battery_wh


def test_flavour_both_flies_the_ardupilot_flavour(tmp_path: Path) -> None:
    # 30x: at 60x a loaded CI machine once judged T3 unserviced on the ArduPilot flavour (its trace
    # was not kept, the cause is not known; this test is about both flavours being flown and
    # judged, not about the speed-up, and 30x halves the vehicle's travel per stalled wall second).
    out = tmp_path / "both"
    done = subprocess.run(
        [sys.executable, "-m", "umca.agent.cli", "experiment", "--campaign", "paper", "--missions", "basic-0002",
         "--strategies", "ours", "--flavour", "both", "--jobs", "2", "--speedup", "30", "--out", str(out)],
        capture_output=True, text=True, timeout=200,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert "flies at" not in done.stderr  # both at the speed-up asked for
    runs = {r["flavour"]: r for r in json.loads((out / "results.json").read_text())["runs"]}
    assert set(runs) == {"px4", "ardupilot"}
    mission = yaml.safe_load((out / runs["px4"]["mission_file"]).read_text())
    for flavour, run in runs.items():
        trace = read_trace(str(out / run["trace_file"]))
        assert trace[0]["flavour"] == flavour and trace[0]["speedup"] == run["speedup"]
        assert run["completed"], run["failure"]
        assert len(run["targets_serviced"]) == len(mission["targets"])
    assert runs["ardupilot"]["speedup"] == runs["px4"]["speedup"] == 30.0
    # ArduPilot's mission item 0 is home: the uploaded count is one more, the commands the same.
    assert runs["ardupilot"]["commands"] == runs["px4"]["commands"]
    modes = {e.get("mode") for e in read_trace(str(out / runs["ardupilot"]["trace_file"])) if e["ev"] == "mode"}
    assert {"GUIDED", "AUTO"} <= modes


def test_sigterm_stops_the_flight_in_progress_and_leaves_no_process(tmp_path: Path) -> None:
    """A SIGTERM (systemd, a cluster's scheduler, kill) stops the campaign as Ctrl-C does: the
    agent, simulator and broker of the flight in progress go with it (they used to be left running:
    an ArduPilot SITL kept flying after its campaign was killed)."""
    import os
    import signal
    import time

    import psutil

    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "umca.agent.cli", "experiment", "--campaign", "paper", "--missions", "basic-0002",
         "--strategies", "ours", "--speedup", "5", "--out", str(out)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)  # fmt: skip
    me = psutil.Process(proc.pid)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not any(
                "umca.agent.cli" in " ".join(c.cmdline()) and " run " in f" {' '.join(c.cmdline())} "
                for c in me.children(recursive=True) if c.is_running()):
            time.sleep(0.2)
        children = me.children(recursive=True)
        assert len(children) >= 3, [c.cmdline() for c in children]  # broker, simulator, agent
        time.sleep(1.0)
        os.kill(proc.pid, signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM
    assert "terminated" in err and "resumes" in err
    _gone, alive = psutil.wait_procs(children, timeout=10)
    assert not alive, [c.cmdline() for c in alive]
