"""End-to-end agent benchmark (issue 4): event -> mission accepted by the vehicle, CPU and memory.

The real system: a broker (mosquitto, or the embedded amqtt broker if mosquitto is missing), the
built-in simulated vehicle (`running_sim`, PX4 then ArduPilot flavour) and the agent as its own
process (`python -m umca.agent.cli run --config ... --mission ...`). Per flavour:

1. wait until the agent's retained status says airborne (above 10 m, a plan published);
2. steady state: ~20 s wall of flying with no events; the agent's CPU (utime + stime from
   /proc/PID/stat over wall time) and memory (VmRSS, VmHWM from /proc/PID/status), and the same
   for its child processes (MAVSDK's mavsdk_server);
3. the burst: events over MQTT every ~1.5 s wall, cycling add_target (a free point beside a leg
   ahead), set_priority, add_no_fly_zone (across a leg ahead), remove_no_fly_zone (that zone);
   each waits for its reply on umca/VID/events/reply. The agent replies only after the new
   mission is uploaded and the vehicle's MISSION_CURRENT confirmed it, so publish -> reply is
   event -> mission accepted by the vehicle. CPU is measured over the burst too.

The agent's own log lines ("plan N (reason): planned in X ms, uploaded in Y ms") give the
breakdown: compute, upload + confirmation, and the rest (MQTT, queueing, the event loop).

Options: --flavours px4,ardupilot  --speedup 8  --events 24  --steady 20  --interval 1.5  --keep DIR
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import json
import math
import os
import platform
import re
import shutil
import signal
import statistics
import sys
import tempfile
import time
import uuid
from collections import defaultdict
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

import shapely  # noqa: E402

from umca.modules import contract  # noqa: E402
from umca.modules.scenarios import zone_across  # noqa: E402
from umca.sitl_scripts.broker import embedded_broker, find_mosquitto, mosquitto_broker  # noqa: E402
from umca.sitl_scripts.rig import Observer, flight_rig  # noqa: E402
from umca.sitl_scripts.sim.trace import read_trace  # noqa: E402

VID = "bench1"
TOPICS = contract.Topics.for_vehicle(contract.PREFIX, VID)
CLK_TCK = os.sysconf("SC_CLK_TCK")
PAGE_KIB = os.sysconf("SC_PAGE_SIZE") // 1024
LOG_TIME = r"(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d),(\d{3})"
EVENT_LINE = re.compile(LOG_TIME + r" INFO umca\.agent: event (\S+): (\w+)")
PLAN_LINE_T = re.compile(LOG_TIME + r" INFO umca\.agent: plan (\d+) \(([^)]*)\):")
# The agent's record of each replan (agent/app.py, Agent._record); the stops are on a line of their own.
PLAN_LINE = re.compile(r"plan (\d+) \(([^)]*)\): planned in ([\d.]+) ms, uploaded in ([\d.]+) ms")
CYCLE = ("add_target", "set_priority", "add_no_fly_zone", "remove_no_fly_zone")

# A lawn-mower patrol: 10 waypoints, ~2.2 km plus the way home, at 5 m/s (~9 simulated minutes):
# at speed-up 8 it outlasts the steady-state window and the event burst. Two obstacles, one on
# a row (the route bends around it), three targets.
MISSION = {
    "version": 1,
    "name": "bench-patrol",
    "origin": {"lat": 47.397742, "lon": 8.545594, "alt": 488.0},
    "home": [0, 0],
    "cruise_altitude": 30,
    "cruise_speed": 5,
    "safety_margin": 5,
    "finish": "return_home",
    "waypoints": [
        {"id": f"W{i + 1}", "at": p}
        for i, p in enumerate(
            [
                [50, 50],
                [400, 50],
                [400, 150],
                [50, 150],
                [50, 250],
                [400, 250],
                [400, 350],
                [50, 350],
                [50, 450],
                [400, 450],
            ]
        )
    ],
    "targets": [
        {"id": "T1", "at": [220, 100], "task": "photo"},
        {"id": "T2", "at": [300, 200], "task": "photo"},
        {"id": "T3", "at": [120, 400], "task": "inspect", "duration": 5},
    ],
    "obstacles": [
        {"id": "O1", "polygon": [[200, 235], [240, 235], [240, 265], [200, 265]]},
        {"id": "O2", "polygon": [[280, 380], [310, 380], [310, 420], [280, 420]], "height": 60},
    ],
}

# The vehicle's URL and id, the broker and the state directory come on the command line (the rig's).
AGENT_CONFIG = """\
vehicle:
  connect_timeout_s: 30
mqtt:
  keepalive_s: 10
agent:
  status_interval_s: 1.0
  log_level: INFO
"""


# --- machine and process measurements -----------------------------------------------------------


def load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "?"


def machine_info() -> list[str]:
    cpu = platform.processor() or "?"
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    mem = "?"
    with contextlib.suppress(OSError, IndexError, ValueError):
        kib = int(
            next(x for x in Path("/proc/meminfo").read_text().splitlines() if x.startswith("MemTotal")).split()[1]
        )
        mem = f"{kib / 1048576:.1f} GiB"
    return [
        f"date: {time.strftime('%Y-%m-%dT%H:%M:%S%z')}",
        f"cpu: {cpu} ({os.cpu_count()} logical CPUs), {mem} RAM; {platform.system()} {platform.release()}",
        f"python: {platform.python_version()} ({sys.executable})",
        f"load average at start (1/5/15 min): {load()} - a shared machine: other engineers' tests and "
        "simulations run on these CPUs, so timings are noisy",
    ]


def descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        with contextlib.suppress(OSError):
            for task in Path(f"/proc/{p}/task").iterdir():
                kids = (task / "children").read_text().split()
                for k in kids:
                    out.append(int(k))
                    todo.append(int(k))
    return out


def cpu_ticks(pid: int) -> int:
    """utime + stime of ``pid`` (all its threads), in clock ticks."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0
    return int(fields[11]) + int(fields[12])  # fields 14 and 15 of proc(5), counted from 'state'


def mem_kib(pid: int) -> dict[str, int]:
    out = {}
    with contextlib.suppress(OSError):
        for line in (Path("/proc") / str(pid) / "status").read_text().splitlines():
            key, _, value = line.partition(":")
            if key in ("VmRSS", "VmHWM"):
                out[key] = int(value.split()[0])
    return out


def comm(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/comm").read_text().strip()
    except OSError:
        return "?"


class CpuWindow:
    """CPU % (of one CPU) of the agent and of its children between start() and stop()."""

    def __init__(self, pid: int) -> None:
        self.pid = pid

    def start(self) -> None:
        self.kids = descendants(self.pid)
        self.t0 = time.monotonic()
        self.a0 = cpu_ticks(self.pid)
        self.k0 = {k: cpu_ticks(k) for k in self.kids}

    def stop(self) -> dict[str, Any]:
        wall = time.monotonic() - self.t0
        agent = (cpu_ticks(self.pid) - self.a0) / CLK_TCK
        kids = {k: (cpu_ticks(k) - v) / CLK_TCK for k, v in self.k0.items()}
        mem = mem_kib(self.pid)
        kid_mem = {k: mem_kib(k) for k in self.kids}
        return {
            "wall_s": wall,
            "agent_cpu_pct": 100 * agent / wall,
            "children_cpu_pct": 100 * sum(kids.values()) / wall,
            "children": {f"{comm(k)}[{k}]": {"cpu_pct": 100 * c / wall, **kid_mem.get(k, {})} for k, c in kids.items()},
            "rss_mib": mem.get("VmRSS", 0) / 1024,
            "hwm_mib": mem.get("VmHWM", 0) / 1024,
            "children_rss_mib": sum(m.get("VmRSS", 0) for m in kid_mem.values()) / 1024,
        }


# --- MQTT observer and operator -----------------------------------------------------------------


class Operator:
    """The benchmark's operator, over the rig's MQTT observer (``umca.sitl_scripts.rig``)."""

    def __init__(self, observer: Observer) -> None:
        self.observer = observer
        self.sent_epoch: dict[str, float] = {}

    @property
    def status(self) -> dict[str, Any]:
        return self.observer.status()

    @property
    def plan(self) -> dict[str, Any]:
        return (self.observer.plans[-1].get("plan") or {}) if self.observer.plans else {}

    @property
    def battery(self) -> list[tuple[float, Any]]:
        return [(s["_wall"], s.get("battery")) for s in self.observer.statuses if s.get("state") == "online"]

    async def wait(self, predicate, timeout: float, what: str) -> Any:  # type: ignore[no-untyped-def]
        try:
            return await self.observer.wait_for(predicate, timeout, what)
        except AssertionError as exc:
            raise RuntimeError(str(exc)) from None

    async def send(self, event: dict[str, Any], timeout: float) -> tuple[float | None, dict[str, Any] | None]:
        """Publish (QoS 1) and wait for the reply: (latency ms or None on timeout, reply)."""
        event = {**contract.envelope(f"bench-{event['type']}-{uuid.uuid4().hex[:8]}", event["type"]), **event}
        self.sent_epoch[event["id"]] = time.time()  # for matching the agent's log timestamps
        sent = time.monotonic()
        await self.observer.publish(json.dumps(event).encode())
        try:
            reply = await self.wait(lambda: self.observer.replies.get(event["id"]), timeout, f"reply to {event['id']}")
        except RuntimeError:
            return None, None
        return (reply["_wall"] - sent) * 1e3, reply

    def progress(self) -> dict[str, Any]:
        return self.status.get("progress") or {}

    def position(self) -> tuple[float, float]:
        p = self.status.get("position") or {}
        return (p.get("x_m", 0.0), p.get("y_m", 0.0))


def blocked_area(extra_zones: list[list[list[float]]], grow: float) -> shapely.Geometry:
    shapes = [shapely.Polygon(o["polygon"]) for o in MISSION["obstacles"]] + [shapely.Polygon(z) for z in extra_zones]
    return shapely.union_all([s.buffer(MISSION["safety_margin"] + grow) for s in shapes])


def legs_ahead(op: Operator) -> list[dict[str, Any]]:
    legs = (op.plan.get("route") or {}).get("legs") or []
    return [leg for leg in legs if len(leg.get("path") or []) >= 2]


def free_point_ahead(op: Operator, zones: list[list[list[float]]], n: int) -> list[float] | None:
    """Beside a leg ahead (40-90 m off its middle), clear of every keep-out by margin + 10 m."""
    blocked = blocked_area(zones, 10.0)
    legs = legs_ahead(op)[1:] or legs_ahead(op)
    for k in range(len(legs)):
        leg = legs[(n + k) % len(legs)]
        (ax, ay), (bx, by) = leg["path"][0], leg["path"][-1]
        length = math.hypot(bx - ax, by - ay)
        if length < 30:
            continue
        mx, my = (ax + bx) / 2, (ay + by) / 2
        for off in (40, -40, 70, -70, 90, -90):
            p = (mx - (by - ay) / length * off, my + (bx - ax) / length * off)
            if not blocked.contains(shapely.Point(p)) and math.hypot(*p) > 20:
                return [round(p[0], 1), round(p[1], 1)]
    return None


def zone_ahead(op: Operator, zid: str) -> list[list[float]] | None:
    """Across a long leg ahead (not the one being flown), clear of stops, home and the vehicle."""
    stops = [tuple(s["at"]) for s in MISSION["waypoints"] + MISSION["targets"]] + [(0.0, 0.0)]
    stops += [tuple(p) for p in op.added_targets]  # type: ignore[attr-defined]
    vehicle = shapely.Point(op.position())
    for leg in legs_ahead(op)[1:]:
        path = leg["path"]
        for a, b in itertools.pairwise(path):
            if math.dist(a, b) < 60:
                continue
            zone = zone_across(None, tuple(a), tuple(b), zid, half_width_m=20.0, half_length_m=8.0)  # type: ignore[arg-type]
            poly = shapely.Polygon(zone.polygon)
            grown = poly.buffer(MISSION["safety_margin"] + 5)
            if any(grown.contains(shapely.Point(s)) for s in stops) or grown.distance(vehicle) < 60:
                continue
            if blocked_area([], 0).intersects(poly):
                continue
            return [[round(x, 1), round(y, 1)] for x, y in zone.polygon]
    return None


# --- one flavour --------------------------------------------------------------------------------


async def run_flavour(
    flavour: str,
    args: argparse.Namespace,
    host: str,
    port: int,
    work: Path,
    *,
    speedup: float,
    with_burst: bool = True,
    label: str | None = None,
) -> dict[str, Any]:
    label = label or flavour
    d = work / label
    d.mkdir(parents=True)
    mission_file = d / "mission.json"
    mission_file.write_text(json.dumps(MISSION))
    result: dict[str, Any] = {"flavour": label, "speedup": speedup, "events": [], "problems": []}
    started = time.monotonic()
    sim = {"flavour": flavour, "speedup": speedup, "extra_args": ("--battery-wh", str(args.battery_wh))}
    async with flight_rig(d, config=AGENT_CONFIG, mission=mission_file, vehicle_id=VID, broker=(host, port), sim=sim,
                          agent_cwd=ROOT, name="bench") as rig:
        op = Operator(rig.observer)
        op.added_targets = []  # type: ignore[attr-defined]
        agent = rig.agent
        try:
            await op.wait(
                lambda: (
                    op.progress().get("phase") == "airborne"
                    and op.plan
                    and (op.status.get("position") or {}).get("rel_alt_m", 0) > 10
                ),
                90,
                "airborne",
            )
            result["airborne_after_s"] = time.monotonic() - started
            await asyncio.sleep(2.0)  # let the take-off transients settle
            window = CpuWindow(agent.pid)
            window.start()
            await asyncio.sleep(args.steady)
            result["steady"] = window.stop()
            result["steady"]["phase_after"] = op.progress().get("phase")
            if with_burst:
                window.start()
                await burst(op, args, result)
                result["burst"] = window.stop()
            result["final_phase"] = op.progress().get("phase")
            result["battery"] = op.battery
        except Exception as exc:  # reported; the other flavour still runs
            result["problems"].append(f"{type(exc).__name__}: {exc}")
        finally:
            result["agent_exit"] = await agent.stop()
            if result["agent_exit"] == -signal.SIGKILL:
                result["problems"].append("agent did not exit within 15 s of SIGTERM (killed)")
        if with_burst and args.bare:
            try:  # the same vehicle, still flying the agent's last mission, now a bare MAVSDK client's
                result["bare_ms"] = await bare_uploads(rig.vehicle.connection_url, args.bare)
            except Exception as exc:
                result["problems"].append(f"bare MAVSDK uploads: {type(exc).__name__}: {exc}")
    trace = read_trace(str(d / "trace.jsonl"))
    result["fence_breaches"] = [e for e in trace if e["ev"] == "fence_breach"]
    result["log"] = (d / "agent.log").read_text(errors="replace")
    result["plan_lines"] = [
        (int(m[1]), m[2], 0, float(m[3]), float(m[4])) for m in PLAN_LINE.finditer(result["log"])
    ]
    result["wall_s"] = time.monotonic() - started
    breakdown(result)
    return result


async def bare_uploads(url: str, n: int) -> list[float]:
    """What a bare MAVSDK 4 client pays for the agent's transfer, on the same vehicle in the same run:
    the mission the vehicle flies (downloaded once), uploaded again and its current item set (MAVSDK
    returns once MISSION_CURRENT shows it), ``n`` times; wall ms each. The floor under the agent's
    event -> mission accepted, which adds MQTT, planning, the pre-upload check, the fence and the reply."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync

    async with Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)) as mavsdk:
        await mavsdk.add_any_connection(url)
        system = await mavsdk.first_autopilot(timeout_s=30)
        if system is None:
            raise TimeoutError(f"no autopilot on {url}")
        mission = MissionRawAsync(system)
        items = await mission.download_mission()
        current = next((k for k, item in enumerate(items) if item.current), 1 if len(items) > 1 else 0)
        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            await mission.upload_mission(items)
            await mission.set_current_mission_item(current)
            times.append((time.perf_counter() - t0) * 1e3)
            await asyncio.sleep(0.2)
        return times


def log_epoch(day_time: str, ms: str) -> float:
    return time.mktime(time.strptime(day_time, "%Y-%m-%d %H:%M:%S")) + int(ms) / 1000


def breakdown(result: dict[str, Any]) -> None:
    """From the agent's log timestamps (ms resolution, same clock): when each event's plan line and
    reply line were logged, relative to our publish."""
    log = result["log"]
    replied = {m[3]: log_epoch(m[1], m[2]) for m in EVENT_LINE.finditer(log)}
    plans = [(log_epoch(m[1], m[2]), m[4]) for m in PLAN_LINE_T.finditer(log)]
    for e in result["events"]:
        if "id" not in e or e["id"] not in replied:
            continue
        sent = e["sent_epoch"]
        # the plan line for this event: the last one of its kind logged between publish and reply
        cands = [t for t, reason in plans if reason == e["kind"] and sent - 0.005 <= t <= replied[e["id"]] + 0.001]
        if cands:
            e["to_plan_logged_ms"] = (cands[-1] - sent) * 1e3
            e["plan_to_reply_logged_ms"] = (replied[e["id"]] - cands[-1]) * 1e3
        e["to_reply_logged_ms"] = (replied[e["id"]] - sent) * 1e3


async def burst(op: Operator, args: argparse.Namespace, result: dict[str, Any]) -> None:
    zones: list[list[list[float]]] = []
    current_zone: str | None = None
    n = 0
    last = time.monotonic() - args.interval
    for k in range(args.events * 2):
        if n >= args.events or op.progress().get("phase") != "airborne":
            break
        kind = CYCLE[k % len(CYCLE)]
        event: dict[str, Any] | None = None
        if kind == "add_target":
            at = free_point_ahead(op, zones, k)
            if at is not None:
                tid = f"B{k + 1}"
                op.added_targets.append(at)  # type: ignore[attr-defined]
                event = {"type": "add_target", "target": {"id": tid, "at": at, "task": "photo"}}
        elif kind == "set_priority":
            pending = op.progress().get("pending_targets") or []
            if pending:
                event = {"type": "set_priority", "priorities": {pending[-1]: 10 + k}}
        elif kind == "add_no_fly_zone":
            poly = zone_ahead(op, f"Z{k + 1}")
            if poly is not None:
                current_zone = f"Z{k + 1}"
                zones.append(poly)
                event = {"type": "add_no_fly_zone", "zone": {"id": current_zone, "polygon": poly}}
        elif kind == "remove_no_fly_zone" and current_zone is not None:
            event = {"type": "remove_no_fly_zone", "zone_id": current_zone}
            current_zone = None
            zones.clear()
        if event is None:
            result["events"].append({"kind": kind, "skipped": "no suitable geometry/target right now"})
            continue
        await asyncio.sleep(max(0.0, last + args.interval - time.monotonic()))
        last = time.monotonic()
        latency, reply = await op.send(event, timeout=args.reply_timeout)
        n += 1
        eid = next(reversed(op.sent_epoch))
        result["events"].append(
            {
                "kind": kind,
                "event": event,
                "latency_ms": latency,
                "id": eid,
                "sent_epoch": op.sent_epoch[eid],
                "result": reply.get("result") if reply else "TIMEOUT",
                "reason": reply.get("reason") if reply else None,
                "dropped": reply.get("dropped") if reply else None,
            }
        )


# --- report -------------------------------------------------------------------------------------


def p90(xs: list[float]) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, math.ceil(0.9 * len(xs)) - 1)]


def what(e: dict[str, Any]) -> Any:
    ev = e.get("event") or {}
    return ev.get("zone") or ev.get("target") or ev.get("priorities") or ev.get("zone_id") or ""


def report(results: list[dict[str, Any]], args: argparse.Namespace) -> list[str]:
    out = ["", f"Table 1 - event -> mission accepted by the vehicle (publish -> reply), ms; speed-up {args.speedup:g}"]
    head = (
        f"{'flavour':<10}{'event':<20}{'n':>4}{'ok':>4}{'median':>9}{'p90':>9}{'max':>9}"
        f"{'plan ms':>9}{'upload ms':>11}{'other ms':>10}"
    )
    out += [head, "-" * len(head)]
    headline = []
    for r in results:
        evs = [e for e in r["events"] if "latency_ms" in e]
        lines = list(r["plan_lines"])
        # The event replans in order: the first plan line is the initial plan (start_mission).
        by_reason: dict[str, list[tuple[float, float]]] = defaultdict(list)
        for _, reason, _, planned, uploaded in lines:
            by_reason[reason].append((planned, uploaded))
        used: dict[str, int] = defaultdict(int)
        for e in evs:
            if e["result"] in ("replanned", "replanned_with_drops"):
                lst = by_reason.get(e["kind"], [])
                i = used[e["kind"]]
                if i < len(lst):
                    e["planned_ms"], e["uploaded_ms"] = lst[i]
                used[e["kind"]] += 1
        for kind in (*CYCLE, "all"):
            sel = [e for e in evs if kind == "all" or e["kind"] == kind]
            lat = [e["latency_ms"] for e in sel if e["latency_ms"] is not None]
            if not sel:
                continue
            ok = sum(e["result"] in ("replanned", "replanned_with_drops") for e in sel)
            pl = [e["planned_ms"] for e in sel if "planned_ms" in e]
            up = [e["uploaded_ms"] for e in sel if "uploaded_ms" in e]
            other = [e["latency_ms"] - e["planned_ms"] - e["uploaded_ms"] for e in sel if "planned_ms" in e]
            if lat:
                out.append(
                    f"{r['flavour']:<10}{kind:<20}{len(sel):>4}{ok:>4}{statistics.median(lat):>9.0f}"
                    f"{p90(lat):>9.0f}{max(lat):>9.0f}"
                    + (
                        f"{statistics.median(pl):>9.1f}{statistics.median(up):>11.0f}{statistics.median(other):>10.0f}"
                        if pl
                        else ""
                    )
                )
            if kind == "all" and lat:
                headline.append(
                    f"  {r['flavour']}: event -> accepted median {statistics.median(lat):.0f} ms, p90 "
                    f"{p90(lat):.0f} ms, max {max(lat):.0f} ms over {len(lat)} events "
                    f"(compute median {statistics.median(pl):.1f} ms)"
                    if pl
                    else ""
                )
    out.append(
        "  ok = replied replanned / replanned_with_drops; plan ms / upload ms = the agent's own log line "
        "(compute; upload incl. MISSION_CURRENT confirmation); other = latency - both (MQTT, event loop)"
    )

    out += ["", "Table 1b - where the latency goes (medians, ms; from the agent's log timestamps, 1 ms resolution)"]
    head = (
        f"{'flavour':<10}{'n':>4}{'latency':>9}{'publish->plan logged':>22}{'of it plan+upload':>19}"
        f"{'plan logged->reply logged':>27}{'reply logged->received':>24}"
    )
    out += [head, "-" * len(head)]
    for r in results:
        sel = [e for e in r["events"] if "to_plan_logged_ms" in e and "planned_ms" in e and e["latency_ms"]]
        if not sel:
            continue

        def m(f, sel=sel):
            return statistics.median(f(e) for e in sel)

        out.append(
            f"{r['flavour']:<10}{len(sel):>4}{m(lambda e: e['latency_ms']):>9.0f}"
            f"{m(lambda e: e['to_plan_logged_ms']):>22.0f}{m(lambda e: e['planned_ms'] + e['uploaded_ms']):>19.0f}"
            f"{m(lambda e: e['plan_to_reply_logged_ms']):>27.0f}"
            f"{m(lambda e: e['latency_ms'] - e['to_reply_logged_ms']):>24.0f}"
        )
    out.append("  publish->plan logged = MQTT in + parsing + apply + plan + pre-upload check + upload/confirm;")
    out.append("  plan logged->reply logged = state persisted, plan summary built and published (retained)")

    out += ["", "Table 1c - the agent beside a bare MAVSDK 4 client on the same vehicle, same run (ms, medians)"]
    head = (f"{'flavour':<10}{'agent n':>8}{'agent':>8}{'bare n':>8}{'bare':>8}{'bare p90':>10}{'gap':>8}"
            f"{'goal gap':>10}")
    out += [head, "-" * len(head)]
    for r in results:
        lat = [e["latency_ms"] for e in r["events"]
               if e.get("latency_ms") and e.get("result", "").startswith("replanned")]
        bare = r.get("bare_ms") or []
        if not lat or not bare:
            continue
        gap = statistics.median(lat) - statistics.median(bare)
        out.append(f"{r['flavour']:<10}{len(lat):>8}{statistics.median(lat):>8.0f}{len(bare):>8}"
                   f"{statistics.median(bare):>8.0f}{p90(bare):>10.0f}{gap:>8.0f}{'<= 10':>10}")
        headline.append(f"  {r['flavour']}: event -> mission accepted {statistics.median(lat):.0f} ms against a bare "
                        f"MAVSDK upload + set current of the same items {statistics.median(bare):.0f} ms: "
                        f"gap {gap:.0f} ms (goal <= 10)")
    out.append("  bare = upload_mission + set_current_mission_item of the mission the vehicle holds, "
               "after the agent stopped")

    out += ["", "Table 2 - agent process at steady state (flying, no events) and during the event burst"]
    head = (
        f"{'flavour':<13}{'x':>3} {'window':<8}{'wall s':>7}{'agent CPU%':>11}{'RSS MiB':>9}{'HWM MiB':>9}"
        f"{'children CPU%':>14}{'child RSS MiB':>14}"
    )
    out += [head, "-" * len(head)]
    for r in results:
        for w in ("steady", "burst"):
            m = r.get(w)
            if not m:
                continue
            out.append(
                f"{r['flavour']:<13}{r['speedup']:>3g} {w:<8}{m['wall_s']:>7.1f}{m['agent_cpu_pct']:>11.1f}"
                f"{m['rss_mib']:>9.1f}"
                f"{m['hwm_mib']:>9.1f}{m['children_cpu_pct']:>14.1f}{m['children_rss_mib']:>14.1f}"
            )
        if r.get("steady"):
            s = r["steady"]
            kids = ", ".join(s["children"])
            if kids:
                out.append(f"{'':<13}children: {kids}")
            headline.append(
                f"  {r['flavour']} (speed-up {r['speedup']:g}): agent at steady state "
                f"{s['agent_cpu_pct']:.1f}% of one CPU, RSS {s['rss_mib']:.0f} MiB (peak {s['hwm_mib']:.0f})"
                + (
                    f"; with its children {s['agent_cpu_pct'] + s['children_cpu_pct']:.1f}% and "
                    f"{s['rss_mib'] + s['children_rss_mib']:.0f} MiB"
                    if kids
                    else ""
                )
            )
    if not any((r.get("steady") or {}).get("children") for r in results):
        out.append("  the agent has no child processes: MAVSDK 4 runs inside the agent's process")
    out.append(
        f"  CPU% = (utime + stime) / SC_CLK_TCK ({CLK_TCK}) / wall x 100, of one CPU (all threads). At speed-up "
        f"{args.speedup:g} the vehicle streams telemetry up to {args.speedup:g}x faster than in real time (capped"
    )
    out.append("  at 25 Hz wall per message), so the speed-up 1 row is the one that stands for a real flight")

    out += ["", "Events and problems"]
    for r in results:
        c = defaultdict(int)
        for e in r["events"]:
            c[e.get("result", "skipped")] += 1
        if not r["events"] and not r["problems"] and not r["fence_breaches"]:
            continue
        out.append(
            f"  {r['flavour']}: airborne after {r.get('airborne_after_s', float('nan')):.1f} s wall; results "
            + ", ".join(f"{k} {v}" for k, v in sorted(c.items()))
            + f"; fence breaches in the trace: {len(r['fence_breaches'])}; phase at the end: "
            f"{r.get('final_phase')}; agent exit code {r.get('agent_exit')}; {r['wall_s']:.0f} s wall"
        )
        for e in r["events"]:
            if e.get("result") not in ("replanned", "replanned_with_drops", None) or e.get("dropped"):
                out.append(
                    f"    {e['kind']} {json.dumps(what(e))}"
                    f": {e.get('result')} - {e.get('reason')} {e.get('dropped') or ''}"
                )
            elif "skipped" in e:
                out.append(f"    {e['kind']}: skipped ({e['skipped']})")
        for p in r["problems"]:
            out.append(f"    PROBLEM: {p}")
        for b in r["fence_breaches"][:3]:
            out.append(f"    fence breach: {b}")
        warn = [
            ln
            for ln in r["log"].splitlines()
            if (" ERROR " in ln or " WARNING " in ln or "Traceback" in ln) and "|Debug]" not in ln
        ]
        if warn:
            out.append(f"    agent log warnings/errors ({len(warn)}), first ones:")
            out += [f"      {ln[:200]}" for ln in warn[:6]]
    out += ["", "Headline", *[h for h in headline if h]]
    return out


async def main_async(args: argparse.Namespace) -> int:
    started = time.monotonic()
    print(
        "\n".join(
            [
                "UMCA agent end-to-end benchmark",
                *machine_info(),
                f"command: {' '.join([Path(sys.executable).name, *sys.argv])}",
            ]
        ),
        flush=True,
    )
    use_mosquitto = find_mosquitto() is not None
    broker = mosquitto_broker() if use_mosquitto else embedded_broker()
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="umca-agent-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    print(
        f"broker: {'mosquitto' if use_mosquitto else 'embedded amqtt (mosquitto not found)'}; flavours "
        f"{args.flavours}; speed-up {args.speedup:g}; {args.events} events per flavour every {args.interval:g} s; "
        f"steady window {args.steady:g} s; work dir {work}",
        flush=True,
    )
    results = []
    try:
        async with broker as (host, port):
            for flavour in args.flavours.split(","):
                r = await run_flavour(flavour, args, host, port, work, speedup=args.speedup)
                print(
                    f"  {flavour}: {len([e for e in r['events'] if 'latency_ms' in e])} events, {r['wall_s']:.0f} s",
                    flush=True,
                )
                results.append(r)
            if args.realtime_steady > 0:
                flavour = args.flavours.split(",")[0]
                r = await run_flavour(
                    flavour,
                    argparse.Namespace(**{**vars(args), "steady": args.realtime_steady}),
                    host,
                    port,
                    work,
                    speedup=1.0,
                    with_burst=False,
                    label=f"{flavour}@1x",
                )
                print(f"  {flavour} at speed-up 1 (steady state only): {r['wall_s']:.0f} s", flush=True)
                results.append(r)
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    print("\n".join(report(results, args)))
    print(f"benchmark wall time: {time.monotonic() - started:.0f} s; load average at end: {load()}")
    if args.json:
        Path(args.json).write_text(
            json.dumps([{k: v for k, v in r.items() if k != "log"} for r in results], indent=1, default=str)
        )
    bad = any(r["problems"] or r["fence_breaches"] for r in results)
    return 1 if bad else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flavours", default="px4,ardupilot")
    ap.add_argument("--speedup", type=float, default=8.0)
    ap.add_argument("--events", type=int, default=24, help="events per flavour")
    ap.add_argument("--interval", type=float, default=1.5, help="wall seconds between events")
    ap.add_argument("--steady", type=float, default=20.0, help="steady-state window, wall seconds")
    ap.add_argument("--reply-timeout", type=float, default=20.0)
    ap.add_argument(
        "--realtime-steady",
        type=float,
        default=20.0,
        help="also measure the steady state at speed-up 1 (first flavour) for this many s; 0: skip",
    )
    ap.add_argument(
        "--battery-wh",
        type=float,
        default=200.0,
        help="simulated battery (the sim's default 80 Wh makes the agent return home on this mission)",
    )
    ap.add_argument("--bare", type=int, default=12, help="bare MAVSDK uploads per flavour after the burst (0: none)")
    ap.add_argument("--keep", help="keep logs and traces in this directory")
    ap.add_argument("--json")
    return asyncio.run(main_async(ap.parse_args()))


if __name__ == "__main__":
    raise SystemExit(main())
