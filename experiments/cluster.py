"""Campaign flights on a Dask cluster (issue 21, item 5): ``umca experiment ... --scheduler tcp://HOST:PORT``.

Each unfinished run is one task (``Client.map(..., pure=False)``: a flight is never a cached
result). On its worker it flies and is judged exactly as a local run is (:func:`fly_and_judge`),
in a scratch directory with a broker and simulator of its own; the files it wrote (trace, log,
the run's record) come back as the task's result and are written into the results directory as
they complete, the record last, so that a campaign stopped part-way resumes where it stopped
(locally or on the cluster) and nothing is flown twice.

Dask rather than a home-made pool: it schedules, retries on a lost worker and scales from two
processes on one machine to a Slurm or Kubernetes cluster (dask-jobqueue, dask-kubernetes) with
the same client code; it is one pure-Python package and one scheduler process. A worker needs
what a local campaign needs: ``umca[sim]`` at the client's version, and mosquitto on its PATH.
"""

from __future__ import annotations

import asyncio
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

from umca.experiments.flight import Disturbances, Station
from umca.experiments.runner import Progress, RunPlan, finished, fly_and_judge, write_inputs

INPUTS = ("missions", "events")  # written by the client itself, from the campaign seed
MISSING = "umca experiment: --scheduler needs Dask's distributed package: pip install 'umca[cluster]'"


def fly_on_worker(run: RunPlan, disturbances: Disturbances) -> dict[str, bytes]:
    """A Dask task: fly and judge ``run`` in a scratch directory; the files it wrote, by relative path."""
    with tempfile.TemporaryDirectory(prefix="umca-flight-") as tmp:
        out = Path(tmp)
        write_inputs(out, [run.case])

        async def fly() -> None:
            async with Station(disturbances, f"w{os.getpid()}", reuse=False) as station:
                await fly_and_judge(out, run, station, None)

        asyncio.run(fly())  # a worker's task thread has no event loop of its own
        return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*"))
                if p.is_file() and p.relative_to(out).parts[0] not in INPUTS}


def keep(out: Path, run: RunPlan, files: dict[str, bytes]) -> dict[str, Any] | None:
    """Write a finished task's files into ``out``, the run's record last (atomically): the record."""
    record_path = f"runs/{run.id}.json"
    for rel, data in files.items():
        target = (out / rel).resolve()
        if rel == record_path or not target.is_relative_to(out.resolve()):
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
    if record_path not in files:
        return None
    target = out / record_path
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_suffix(".tmp")
    tmp.write_bytes(files[record_path])
    tmp.replace(target)
    return finished(out, run)


async def _reachable(scheduler: str, timeout_s: float = 10.0) -> None:
    """Raise OSError at once if nothing listens at the scheduler's address (Dask's client would
    retry for its whole connect timeout before saying so)."""
    host, _, port = scheduler.partition("://")[2].rpartition(":")
    async with asyncio.timeout(timeout_s):
        _, writer = await asyncio.open_connection(host.strip("[]"), int(port))
    writer.close()
    await writer.wait_closed()


async def run_on_cluster(out: Path, runs: list[RunPlan], scheduler: str,
                         disturbances: Disturbances) -> list[dict[str, Any]]:
    """Fly what is not finished yet on the Dask cluster at ``scheduler``, streaming the results in."""
    try:
        from distributed import Client, as_completed
    except ImportError as exc:
        raise SystemExit(MISSING) from exc
    (out / "runs").mkdir(parents=True, exist_ok=True)
    done = {r.id: rec for r in runs if (rec := finished(out, r)) is not None}
    todo = [r for r in runs if r.id not in done]
    if todo:
        await _reachable(scheduler)
    progress = Progress(len(runs), len(done))
    if todo:
        async with Client(scheduler, asynchronous=True, timeout="30s") as client:
            futures = client.map(fly_on_worker, todo, [disturbances] * len(todo), pure=False,
                                 key=[f"umca-flight-{r.id}-{os.getpid()}" for r in todo])
            by_key = {f.key: run for f, run in zip(futures, todo, strict=True)}
            async for future in as_completed(futures):
                run = by_key[future.key]
                try:
                    record = keep(out, run, await future)
                except Exception as exc:  # one broken run must not end the campaign: it stays unfinished
                    sys.stderr.write(f"\numca experiment: {run.id} not finished on the cluster ({exc!r}); "
                                     "a re-run flies it again\n")
                    continue
                if record is not None:
                    done[run.id] = record
                    progress.step(record)
    progress.close()
    return [done[r.id] for r in runs if r.id in done]
