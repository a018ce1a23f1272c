"""``umca experiment --scheduler``: a seeded campaign flown on a Dask cluster (a scheduler and two
workers on 127.0.0.1, real processes) gives the verdicts the same campaign gives flown here, its
files land in the results directory as a local run's do, and a second invocation flies nothing."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from umca.sitl_scripts.broker import find_mosquitto, free_port

pytestmark = [pytest.mark.e2e, pytest.mark.skipif(find_mosquitto() is None, reason="needs mosquitto")]

DASK = shutil.which("dask", path=os.path.dirname(sys.executable)) or shutil.which("dask")
# 15x, not 30x: a dynamic mission's verdict hangs on where the vehicle is when each replan's upload
# is in, and a loaded CI machine (this test's two Dask workers beside the suite's own) stalled an
# upload long enough at 30x for the vehicle to fly past its lead-in, PX4 to turn back across a
# zone's corner (its geofence held it there) and the cluster's run to miss two targets the local one
# serviced. Half the speed-up halves the vehicle's travel per stalled wall second.
ARGS = ["--campaign", "paper", "--runs", "5", "--missions", "basic-0000,dynamic-0000",
        "--strategies", "ours,fixed", "--speedup", "15", "--flavour", "px4"]  # 4 runs
# A run's verdict: completed or not, what was serviced and missed, which zones and obstacles were entered
# (how many track samples fell inside one is a matter of timing, not of the verdict).
VERDICT = ("completed", "targets_serviced", "targets_missed", "zone_incursions", "obstacle_incursions")


@contextlib.contextmanager
def dask_cluster(tmp_path: Path) -> Iterator[str]:
    """``dask scheduler`` and two ``dask worker`` processes of one thread each, on 127.0.0.1."""
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    logs = tmp_path / "dask"
    logs.mkdir()
    procs = [subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              stdout=subprocess.DEVNULL, stderr=(logs / "scheduler.log").open("wb"))]
    try:
        for k in range(2):
            procs.append(subprocess.Popen(
                [DASK, "worker", address, "--nthreads", "1", "--nworkers", "1", "--no-dashboard",
                 "--local-directory", str(logs / f"w{k}"), "--name", f"w{k}"],
                stdout=subprocess.DEVNULL, stderr=(logs / f"worker{k}.log").open("wb")))
        _wait_for_workers(address, 2)
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def _wait_for_workers(address: str, n: int) -> None:
    from distributed import Client

    with Client(address, timeout="60s") as client:
        client.wait_for_workers(n, timeout=60)


def experiment(out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    done = subprocess.run([sys.executable, "-m", "umca.agent.cli", "experiment", *ARGS, "--out", str(out), *extra],
                          capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stderr[-2000:]
    return done


def verdicts(out: Path) -> dict[str, tuple]:
    runs = json.loads((out / "results.json").read_text())["runs"]
    return {r["id"]: tuple(sorted(r[k]) if isinstance(r[k], dict) else r[k] for k in VERDICT) for r in runs}


@pytest.mark.timeout(900)
@pytest.mark.skipif(DASK is None, reason="needs Dask's distributed (pip install 'umca[cluster]')")
def test_a_campaign_on_a_dask_cluster_gives_the_local_verdicts(tmp_path: Path) -> None:
    local, remote = tmp_path / "local", tmp_path / "remote"
    experiment(local, "--jobs", "2")
    with dask_cluster(tmp_path) as address:
        t0 = time.monotonic()
        experiment(remote, "--scheduler", address)
        cluster_s = time.monotonic() - t0
        again = experiment(remote, "--scheduler", address)  # resumed: all four are finished
    print(f"\n4 runs on the 2-worker cluster in {cluster_s:.0f} s")
    assert verdicts(remote) == verdicts(local) and len(verdicts(local)) == 4
    meta = json.loads((remote / "results.json").read_text())["meta"]
    assert meta["scheduler"] == address and [i["flown"] for i in meta["invocations"]] == [4, 0], meta["invocations"]
    assert "0 runs" not in again.stdout
    for run in json.loads((remote / "results.json").read_text())["runs"]:
        assert (remote / run["trace_file"]).stat().st_size > 0  # streamed back with the record
        assert (remote / "logs" / run["id"] / "agent.log").exists()


def test_a_bad_scheduler_address_is_one_line(tmp_path: Path) -> None:
    for address, why in (("127.0.0.1:8786", "expected tcp://HOST:PORT"),
                         (f"tcp://127.0.0.1:{free_port()}", "cannot reach the Dask scheduler")):
        done = subprocess.run([sys.executable, "-m", "umca.agent.cli", "experiment", *ARGS, "--out",
                               str(tmp_path / "x"), "--scheduler", address],
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == 2 and why in done.stderr, done.stderr
        assert len(done.stderr.strip().splitlines()) == 1, done.stderr
