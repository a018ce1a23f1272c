"""``umca sim`` as a process: arguments, signals, the trace on disk, and MAVProxy as a GCS."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from umca.sitl_scripts.sim.harness import free_udp_port, running_sim

from .gcs_util import GCS
from .test_pymavlink_protocol import route

REPO_ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.timeout(60)
SIM = [sys.executable, "-m", "umca.sitl_scripts.sim_cli"]


@pytest.mark.parametrize("argv, words", [
    (["--home", "1,2"], "LAT,LON,ALT"),
    (["--speedup", "0"], "--speedup"),
    (["--flavour", "inav"], "invalid choice"),
    (["--wind", "fast"], "--wind"),
    (["--api-port", "70000"], "--api-port"),
    (["--world", "/nonexistent/world.yaml"], "cannot read world file"),
    (["--bogus"], "unrecognized"),
    (["--loss", "150"], "--loss"),
    (["--latency", "-5"], "--latency"),
    (["--link-drop", "5"], "--link-drop"),
    (["--takeoff-refusal-s", "-1"], "--takeoff-refusal-s"),
])
def test_bad_arguments_one_line_on_stderr(argv, words):
    done = subprocess.run(SIM + argv, cwd=REPO_ROOT, capture_output=True, text=True, timeout=20)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and lines[0].startswith("umca sim:")


def test_external_sitl_not_installed_is_a_clear_error():
    env = {k: v for k, v in os.environ.items()
           if k not in ("PX4_AUTOPILOT_DIR", "ARDUPILOT_DIR", "ARDUPILOT_BIN")}
    for which, var in (("px4", "PX4_AUTOPILOT_DIR"), ("ardupilot", "ARDUPILOT_DIR")):
        done = subprocess.run([*SIM, "--external", which], cwd=REPO_ROOT, env=env,
                              capture_output=True, text=True, timeout=20)
        assert done.returncode == 3 and var in done.stderr
        assert len(done.stderr.strip().splitlines()) == 1


def _sitl_args(tmp_path, *params: str):
    import argparse
    return argparse.Namespace(api_port=14540, gcs_port=14550, speedup=5.0, home="47.4,8.5,488",
                              instance=0, workdir=str(tmp_path / "work"), param=list(params))


def test_real_sitls_get_a_25_minute_battery_unless_told(tmp_path, monkeypatch):
    """PX4 SITL's 60 s pack (SIM_BAT_DRAIN) and copter.parm's 3300 mAh (~7 min in the air,
    measured) end a paper mission early; each SITL gets a 25-minute pack unless --param says."""
    from umca.sitl_scripts import external

    px4 = tmp_path / "PX4"
    (px4 / "build" / "px4_sitl_default" / "bin").mkdir(parents=True)
    (px4 / "build" / "px4_sitl_default" / "bin" / "px4").write_text("")
    monkeypatch.setenv("PX4_AUTOPILOT_DIR", str(px4))
    _cmd, env, _cwd = external.px4_command(_sitl_args(tmp_path))
    assert env["PX4_PARAM_SIM_BAT_DRAIN"] == "1500"
    _cmd, env, _cwd = external.px4_command(_sitl_args(tmp_path, "SIM_BAT_DRAIN=60"))
    assert env["PX4_PARAM_SIM_BAT_DRAIN"] == "60"

    tree = tmp_path / "ardupilot"
    (tree / "build" / "sitl" / "bin").mkdir(parents=True)
    (tree / "build" / "sitl" / "bin" / "arducopter").write_text("")
    (tree / external.COPTER_DEFAULTS).parent.mkdir(parents=True)
    (tree / external.COPTER_DEFAULTS).write_text("BATT_CAPACITY 3300\n")
    monkeypatch.delenv("ARDUPILOT_BIN", raising=False)
    monkeypatch.setenv("ARDUPILOT_DIR", str(tree))
    for given, held in (((), "BATT_CAPACITY 12500"), (("BATT_CAPACITY=3300",), "BATT_CAPACITY 3300")):
        cmd, _env, _cwd = external.ardupilot_command(_sitl_args(tmp_path, *given))
        defaults = cmd[cmd.index("--defaults") + 1].split(",")
        assert defaults[0].endswith("copter.parm")  # read first, then ours over it
        assert Path(defaults[1]).read_text().splitlines() == [held]


def test_umca_cli_dispatches_sim():
    done = subprocess.run([sys.executable, "-m", "umca.agent.cli", "sim", "--help"], cwd=REPO_ROOT,
                          capture_output=True, text=True, timeout=30)
    assert done.returncode == 0 and "--flavour" in done.stdout and "--world" in done.stdout


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_exits_cleanly_with_trace_flushed(tmp_path, sig):
    world = tmp_path / "world.json"
    world.write_text(json.dumps({"obstacles": [
        {"name": "mast", "polygon": [[10, 10], [12, 10], [12, 12]], "height_m": 30}]}))
    trace = tmp_path / "trace.jsonl"
    proc = subprocess.Popen([*SIM, "--speedup", "10", "--api-port", str(free_udp_port()),
                             "--gcs-port", str(free_udp_port()), "--trace", str(trace),
                             "--world", str(world), "--wind", "4,90", "--gps-noise", "1"],
                            cwd=REPO_ROOT, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().startswith("READY")
    time.sleep(0.5)
    proc.send_signal(sig)
    assert proc.wait(10) == 0
    events = [json.loads(line) for line in trace.read_text().splitlines()]
    assert events[0]["ev"] == "start" and events[0]["wind"] == [4.0, 90.0]
    assert events[1]["ev"] == "world" and events[1]["obstacles"][0]["name"] == "mast"
    assert events[-1]["ev"] == "end" and events[-1]["t"] > 3.0
    assert sum(e["ev"] == "track" for e in events) > 10


async def test_mavproxy_downloads_the_mission_the_vehicle_holds(tmp_path):
    mavproxy = Path(sys.executable).parent / "mavproxy.py"
    assert mavproxy.exists(), "MAVProxy (in the test extra) is not installed"
    saved = tmp_path / "way.txt"
    async with running_sim(flavour="ardupilot", speedup=10) as sim:
        gcs = GCS(sim.api_port)
        mission = route(gcs, 4, home0=True)
        ack, _ = gcs.upload(mission)
        assert ack.type == 0
        gcs.close()
        proc = await asyncio.create_subprocess_exec(
            sys.executable, str(mavproxy), f"--master=udpin:127.0.0.1:{sim.gcs_port}",
            f"--state-basedir={tmp_path}", stdin=asyncio.subprocess.PIPE,
            stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.DEVNULL)
        try:
            await asyncio.sleep(1.5)
            proc.stdin.write(b"wp list\n")
            await proc.stdin.drain()
            await asyncio.sleep(1.5)
            for _ in range(20):
                proc.stdin.write(f"wp save {saved}\n".encode())
                await proc.stdin.drain()
                await asyncio.sleep(0.5)
                if saved.exists() and len(saved.read_text().splitlines()) == 1 + len(mission):
                    break
        finally:
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
    rows = [line.split("\t") for line in saved.read_text().splitlines()[1:]]
    assert [int(r[3]) for r in rows] == [m.command for m in mission]
    # the file keeps 6 decimals (~10 cm)
    assert all(abs(float(r[8]) * 1e7 - m.x) < 20 for r, m in zip(rows[1:], mission[1:], strict=False))
