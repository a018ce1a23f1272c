"""Reply latency under a flood (issue: one bad message must never stop the agent).

The real system: mosquitto, the simulated vehicle (PX4 flavour) and the agent as its own process,
flying ``agent_bench.MISSION``. Once airborne, a separate publisher process sends N events at once
(by default 2000: valid add_target events and hostile payloads from the seeded corpus, half each),
and a ``return_home`` once the agent has started to refuse for load. Printed: replies per result,
events never answered, reply latency p50/p99 (the agent's own ``handled_ms``, receipt to reply,
and publish to reply as a client sees it), the return home's latency, and the longest gap between
two statuses the agent published.

    python benchmarks/flood_bench.py [--events 2000] [--speedup 10]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import json
import signal
import statistics
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import aiomqtt  # noqa: E402
from agent_bench import AGENT_CONFIG, MISSION, TOPICS, VID, machine_info  # noqa: E402
from hostile import hostile_events  # noqa: E402

from umca.agent.errors import EventError  # noqa: E402
from umca.modules import contract  # noqa: E402
from umca.modules.contract import parse_event  # noqa: E402
from umca.modules.geodesy import LocalFrame  # noqa: E402
from umca.modules.mission import GeoPoint  # noqa: E402
from umca.sitl_scripts.broker import mosquitto_broker  # noqa: E402
from umca.sitl_scripts.sim.harness import running_sim  # noqa: E402

FLOODER = """
import asyncio, sys, aiomqtt
async def main(host, port, topic, path):
    payloads = open(path, "rb").read().split(b"\\0\\n")[:-1]
    async with aiomqtt.Client(host, port=int(port), identifier="flooder", max_inflight_messages=500) as c:
        await asyncio.gather(*(c.publish(topic, p, qos=1) for p in payloads))
asyncio.run(main(*sys.argv[1:]))
"""


def flood(count: int) -> tuple[list[bytes], dict[str, float]]:
    valid = [json.dumps(contract.envelope(f"flood-{k}", "add_target", target={
                 "id": f"F{k}", "at": [150 + k % 40, 150 + k // 40], "task": "photo"})).encode()
             for k in range(count // 2)]
    hostile = [p for p in hostile_events(7, count * 2) if b"fz-" in p and not _valid(p)][: count - len(valid)]
    payloads = [p for pair in itertools.zip_longest(valid, hostile) for p in pair if p is not None]
    return payloads, {}


def _valid(payload: bytes) -> bool:
    """Still a valid event (a mutation can leave one intact): not part of the hostile half."""
    try:
        parse_event(payload, max_bytes=65536, frame=LocalFrame(GeoPoint(47.397742, 8.545594, 488.0)))
    except EventError:
        return False
    return True


def pct(xs: list[float], q: float) -> float:
    return statistics.quantiles(xs, n=100)[q - 1] if len(xs) >= 2 else (xs[0] if xs else float("nan"))


async def run(args: argparse.Namespace) -> int:
    work = Path(tempfile.mkdtemp(prefix="umca-flood-"))
    replies: dict[str, tuple[float, dict[str, Any]]] = {}
    statuses: list[dict[str, Any]] = []
    async with mosquitto_broker() as (host, port), running_sim(flavour="px4", speedup=args.speedup,
                                                         trace=work / "trace.jsonl") as sim:
        mission = work / "mission.json"
        mission.write_text(json.dumps(MISSION))
        config = work / "agent.yaml"
        config.write_text(AGENT_CONFIG.format(url=sim.connection_url, vid=VID, host=host, port=port,
                                              state=work / "state"))
        async with aiomqtt.Client(host, port=port, identifier=f"obs-{uuid.uuid4().hex[:6]}") as client:
            await client.subscribe(TOPICS.status, qos=1)
            await client.subscribe(TOPICS.reply, qos=1)

            async def listen() -> None:
                async for m in client.messages:
                    data = json.loads(bytes(m.payload))  # type: ignore[arg-type]
                    if str(m.topic) == TOPICS.status and data.get("state") == "online":
                        statuses.append(data)
                    elif str(m.topic) == TOPICS.reply:
                        replies.setdefault(data["id"], (time.monotonic(), data))
            listener = asyncio.create_task(listen())
            with (work / "agent.log").open("w") as log:
                agent = await asyncio.create_subprocess_exec(
                    sys.executable, "-m", "umca.agent.cli", "run", "--config", str(config), "--mission", str(mission),
                    cwd=str(ROOT), stdin=asyncio.subprocess.DEVNULL, stdout=log, stderr=asyncio.subprocess.STDOUT)
            try:
                async with asyncio.timeout(90):
                    while not (statuses and ((statuses[-1].get("position") or {}).get("rel_alt_m", 0) > 10)):
                        await asyncio.sleep(0.2)
                payloads, _ = flood(args.events)
                path = work / "flood.bin"
                path.write_bytes(b"".join(p + b"\0\n" for p in payloads))
                started = time.monotonic()
                flooder = await asyncio.create_subprocess_exec(sys.executable, "-c", FLOODER, host,
                                                               str(port), TOPICS.events, str(path))
                async with asyncio.timeout(60):
                    while not any("busy" in (r.get("reason") or "") for _, r in replies.values()):
                        await asyncio.sleep(0.01)
                home_sent = time.monotonic()
                await client.publish(TOPICS.events, json.dumps(contract.envelope("home", "return_home")), qos=1)
                await flooder.wait()
                sent_done = time.monotonic()
                ids = {json.loads(p)["id"] for p in payloads if b'"id": "flood-' in p[:40]}
                async with asyncio.timeout(120):
                    while not (ids <= set(replies) and "home" in replies):
                        await asyncio.sleep(0.1)
                finished = time.monotonic()
            finally:
                agent.send_signal(signal.SIGTERM)
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(15):
                        await agent.wait()
                listener.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await listener
    handled = [r["handled_ms"] for _, r in replies.values() if "handled_ms" in r]
    results: dict[str, int] = {}
    for _, r in replies.values():
        key = r["result"] + (" (busy)" if (r.get("reason") or "").startswith("busy:") else "")
        results[key] = results.get(key, 0) + 1
    times = [s["t"] for s in statuses if s["t"] >= time.time() - (time.monotonic() - started)]
    gap = max((b - a for a, b in itertools.pairwise(times)), default=float("nan"))
    home_t, home = replies["home"]
    print("\n".join(machine_info()))
    print(f"flood: {len(payloads)} events ({len(ids)} valid add_target, the rest hostile), speed-up {args.speedup:g}")
    print(f"  published in {sent_done - started:.2f} s; every id answered after {finished - started:.2f} s")
    print(f"  replies: {len(replies)} ({', '.join(f'{k} {v}' for k, v in sorted(results.items()))})")
    print(f"  reply latency, receipt -> reply (handled_ms): p50 {pct(handled, 50):.1f} ms, "
          f"p99 {pct(handled, 99):.1f} ms, max {max(handled):.1f} ms")
    print(f"  return_home: {home['result']} {home['handled_ms']:.1f} ms after receipt, "
          f"{(home_t - home_sent) * 1e3:.0f} ms after it was published into the flood")
    print(f"  longest gap between two published statuses: {gap:.2f} s (interval 1 s)")
    print(f"  agent exit {agent.returncode}; logs in {work}")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--events", type=int, default=2000)
    parser.add_argument("--speedup", type=float, default=10.0)
    return asyncio.run(run(parser.parse_args()))


if __name__ == "__main__":
    sys.exit(main())
