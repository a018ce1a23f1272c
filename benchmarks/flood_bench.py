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
import itertools
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from agent_bench import AGENT_CONFIG, MISSION, TOPICS, VID, machine_info  # noqa: E402
from hostile import hostile_events  # noqa: E402

from umca.agent.errors import EventError  # noqa: E402
from umca.modules import contract  # noqa: E402
from umca.modules.contract import parse_event  # noqa: E402
from umca.modules.geodesy import LocalFrame  # noqa: E402
from umca.modules.mission import GeoPoint  # noqa: E402
from umca.sitl_scripts.rig import flight_rig  # noqa: E402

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
    mission = work / "mission.json"
    mission.write_text(json.dumps(MISSION))
    async with flight_rig(work, config=AGENT_CONFIG, mission=mission, vehicle_id=VID, sim={"speedup": args.speedup},
                          agent_cwd=ROOT, name="flood-obs") as rig:
        observer, agent = rig.observer, rig.agent
        host, port = rig.host, rig.port
        replies = observer.replies
        try:
            await observer.wait_for(lambda: (observer.status().get("position") or {}).get("rel_alt_m", 0) > 10,
                                    90, "airborne above 10 m")
            payloads, _ = flood(args.events)
            path = work / "flood.bin"
            path.write_bytes(b"".join(p + b"\0\n" for p in payloads))
            started = time.monotonic()
            flooder = await asyncio.create_subprocess_exec(sys.executable, "-c", FLOODER, host,
                                                           str(port), TOPICS.events, str(path))
            await observer.wait_for(lambda: any("busy" in (r.get("reason") or "") for r in replies.values()),
                                    60, "a busy refusal")
            home_sent = time.monotonic()
            await observer.publish(json.dumps(contract.envelope("home", "return_home")).encode())
            await flooder.wait()
            sent_done = time.monotonic()
            ids = {json.loads(p)["id"] for p in payloads if b'"id": "flood-' in p[:40]}
            await observer.wait_for(lambda: ids <= set(replies) and "home" in replies, 120, "every reply")
            finished = time.monotonic()
        finally:
            agent_exit = await agent.stop()
    statuses = [s for s in observer.statuses if s.get("state") == "online"]
    twice = sorted(i for i, n in observer.reply_counts.items() if n > 1)
    handled = [r["handled_ms"] for r in replies.values() if "handled_ms" in r]
    results: dict[str, int] = {}
    for r in replies.values():
        key = r["result"] + (" (busy)" if (r.get("reason") or "").startswith("busy:") else "")
        results[key] = results.get(key, 0) + 1
    times = [s["t"] for s in statuses if s["t"] >= time.time() - (time.monotonic() - started)]
    gap = max((b - a for a, b in itertools.pairwise(times)), default=float("nan"))
    home = replies["home"]
    home_t = home["_wall"]
    print("\n".join(machine_info()))
    print(f"flood: {len(payloads)} events ({len(ids)} valid add_target, the rest hostile), speed-up {args.speedup:g}")
    print(f"  published in {sent_done - started:.2f} s; every id answered after {finished - started:.2f} s")
    print(f"  replies: {len(replies)} ({', '.join(f'{k} {v}' for k, v in sorted(results.items()))}); "
          f"answered twice: {', '.join(twice) or 'none'}")
    print(f"  reply latency, receipt -> reply (handled_ms): p50 {pct(handled, 50):.1f} ms, "
          f"p99 {pct(handled, 99):.1f} ms, max {max(handled):.1f} ms")
    print(f"  return_home: {home['result']} {home['handled_ms']:.1f} ms after receipt, "
          f"{(home_t - home_sent) * 1e3:.0f} ms after it was published into the flood")
    print(f"  longest gap between two published statuses: {gap:.2f} s (interval 1 s)")
    print(f"  agent exit {agent_exit}; logs in {work}")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--events", type=int, default=2000)
    parser.add_argument("--speedup", type=float, default=10.0)
    return asyncio.run(run(parser.parse_args()))


if __name__ == "__main__":
    sys.exit(main())
