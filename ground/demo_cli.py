"""``umca demo``: the whole system on one machine, with nothing else installed.

Starts an MQTT broker (embedded amqtt, unless ``--mqtt-host`` names one), the built-in simulated
vehicle at speed-up, and the real agent (``umca run``, a separate process as on a companion
computer); then plays the operator: during the flight it injects a new target, a no-fly zone
across the route ahead and a priority change, showing live status lines. It ends with a report
(``report.md`` and ``report.png``: planned routes, the track the vehicle really flew, the zones)
and exits 0 only if the mission completed and no zone was entered.

With ``--console`` the operator console (``umca console``) runs on the demo's broker too: open the
URL it prints to watch the flight and interfere with it (draw a zone, place a target, pause...).
The flight is slower then (speed-up 5 unless given), and once it is over the demo stays up for
``--linger`` seconds, or until Ctrl-C, before it writes its report.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from umca.modules import contract
from umca.sitl_scripts.rig import AgentProcess, Observer, flight_rig

DEMO_VEHICLE = "demo1"

DEFAULT_MISSION = "dynamic.yaml"
# The agent's configuration for the demo (the vehicle, the broker and the state directory are given on
# its command line by the rig): a status twice a second for the operator's console line.
AGENT_CONFIG = json.dumps({"vehicle": {"connect_timeout_s": 30}, "mqtt": {"keepalive_s": 10},
                           "agent": {"status_interval_s": 0.5}})
SPEEDUP, CONSOLE_SPEEDUP = 20.0, 5.0  # with the console a newcomer needs time to watch and act
TIMEOUT_S, CONSOLE_TIMEOUT_S = 240.0, 900.0
LINGER_S = 300.0


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--mission", help="mission file (default: the packaged config/missions/dynamic.yaml)")
    parser.add_argument("--flavour", choices=("px4", "ardupilot"), default="px4",
                        help="simulated autopilot (default px4)")
    parser.add_argument("--speedup", type=float, default=None,
                        help=f"simulation speed-up (default {SPEEDUP:g}; {CONSOLE_SPEEDUP:g} with --console)")
    parser.add_argument("--out", default="out/demo", metavar="DIR", help="where the report goes (default out/demo)")
    parser.add_argument("--mqtt-host", help="use this broker instead of starting an embedded one")
    parser.add_argument("--mqtt-port", type=int, default=1883, help="port of --mqtt-host (default 1883)")
    parser.add_argument("--seed", type=int, default=1, help="simulator seed (wind gusts, GPS noise)")
    parser.add_argument("--wind", default="3,270",
                        help="steady wind SPEED_M_S,FROM_DEG for the simulator (default 3,270)")
    parser.add_argument("--gps-noise", type=float, default=0.5, help="GPS noise sigma in metres (default 0.5)")
    parser.add_argument("--timeout", type=float, default=None,
                        help=f"give up after this many wall seconds (default {TIMEOUT_S:g}; "
                             f"{CONSOLE_TIMEOUT_S:g} with --console)")
    console = parser.add_argument_group("operator console")
    console.add_argument("--console", action="store_true", help="also serve the operator console on the demo's broker")
    console.add_argument("--console-listen", default="127.0.0.1:8080", metavar="HOST:PORT",
                         help="the console's address (default 127.0.0.1:8080; loopback only)")
    console.add_argument("--linger", type=float, default=LINGER_S, metavar="SECONDS",
                         help=f"with --console: stay up this long after the flight, or until Ctrl-C "
                              f"(default {LINGER_S:g})")


def missing_extra(*modules: str) -> str | None:
    """The modules of the ``umca[demo]`` extra that are not installed, as one line, or None."""
    import importlib.util
    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    return None if not missing else f"needs the demo extra: pip install 'umca[demo]' (missing: {', '.join(missing)})"


def run(args: argparse.Namespace) -> int:
    if (why := missing_extra("pymavlink", "amqtt", "matplotlib", *(("aiohttp",) if args.console else ()))) is not None:
        print(f"umca demo: {why}", file=sys.stderr)
        return 2
    args.speedup = args.speedup if args.speedup is not None else CONSOLE_SPEEDUP if args.console else SPEEDUP
    args.timeout = args.timeout if args.timeout is not None else CONSOLE_TIMEOUT_S if args.console else TIMEOUT_S
    if args.speedup <= 0 or args.speedup > 100:
        print("umca demo: --speedup must be in (0, 100]", file=sys.stderr)
        return 2
    if args.console:
        from umca.ground.console.cli import UsageError, parse_listen
        from umca.ground.console.server import is_loopback
        try:
            args.console_address = parse_listen(args.console_listen)
        except UsageError as exc:
            print(f"umca demo: --console-{str(exc).removeprefix('--')}", file=sys.stderr)
            return 2
        if not is_loopback(args.console_address[0]):
            print("umca demo: --console-listen: the demo's console listens on loopback only", file=sys.stderr)
            return 2
    try:
        return asyncio.run(_demo(args))
    except DemoError as exc:
        print(f"umca demo: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:  # the console's address is taken
        print(f"umca demo: {exc}", file=sys.stderr)
        return 1


class DemoError(RuntimeError):
    pass


class Operator:
    """What the operator sees on MQTT (the rig's observer), and when it sent each event."""

    def __init__(self, observer: Observer) -> None:
        self.observer = observer
        self.sent_at: dict[str, float] = {}

    @property
    def status(self) -> dict[str, Any]:
        return self.observer.status()

    def progress(self) -> dict[str, Any]:
        return self.status.get("progress") or {}

    @property
    def plans(self) -> list[dict[str, Any]]:
        return [p.get("plan", {}) for p in self.observer.plans]

    @property
    def replies(self) -> dict[str, dict[str, Any]]:
        return self.observer.replies

    @property
    def errors(self) -> list[dict[str, Any]]:
        return self.observer.errors

    def latency_ms(self, event_id: str) -> float:
        """From sending the event to its reply (the reply's receipt if it was not ours)."""
        received = self.replies[event_id]["_wall"]
        return (received - self.sent_at.get(event_id, received)) * 1e3

    async def next_message(self, timeout: float) -> None:
        """Until the next message on the vehicle's topics, or ``timeout`` seconds."""
        seen = self.observer.received
        with contextlib.suppress(AssertionError):
            await self.observer.wait_for(lambda: self.observer.received > seen, timeout, "a message")


async def _demo(args: argparse.Namespace) -> int:
    from umca.agent.mission_io import load_mission
    from umca.modules.mission_schema import MissionError

    mission_path = Path(args.mission) if args.mission else _packaged_mission()
    try:
        spec = load_mission(mission_path)
    except MissionError as exc:
        raise DemoError(str(exc)) from None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # A fresh flight: the state of an earlier demo in the same directory would say its mission was flown.
    shutil.rmtree(out / "state", ignore_errors=True)
    (out / "trace.jsonl").unlink(missing_ok=True)
    async with contextlib.AsyncExitStack() as stack:
        host, port = await _broker(stack, args)
        if args.console:
            await _console(stack, args, host, port)
        home = f"{spec.origin.lat_deg},{spec.origin.lon_deg},{spec.origin.alt_m}"
        sim = {"flavour": args.flavour, "speedup": args.speedup, "seed": args.seed,
               "extra_args": ("--home", home, "--wind", args.wind, "--gps-noise", str(args.gps_noise))}
        rig = await stack.enter_async_context(flight_rig(
            out, config=AGENT_CONFIG, mission=mission_path, vehicle_id=DEMO_VEHICLE, broker=(host, port), sim=sim,
            name="umca-demo-operator"))
        print(f"vehicle  simulated {args.flavour} vehicle at {args.speedup:g}x, "
              f"MAVLink on {rig.vehicle.connection_url}")
        print(f"agent    umca run (pid {rig.agent.pid}), log in {rig.agent.log}")
        operator = Operator(rig.observer)
        script = _Script(spec)
        completed = await _operate(operator, script, rig.agent, args)
        if args.console:
            await _linger(args.linger)
    # The simulator has stopped and flushed its trace: judge the flight from it, not from the agent.
    return _report(out, script.mission_now(), operator, rig.vehicle.trace, completed)


async def _console(stack: contextlib.AsyncExitStack, args: argparse.Namespace, host: str, port: int) -> None:
    """The operator console on the demo's broker, in this process (the demo's agent uses prefix umca)."""
    from umca.agent.config import MqttConfig
    from umca.ground.console.server import ConsoleServer, ConsoleSettings

    listen_host, listen_port = args.console_address
    settings = ConsoleSettings(mqtt=MqttConfig(host=host, port=port), host=listen_host, port=listen_port)
    server = await stack.enter_async_context(ConsoleServer(settings))
    print(f"console  {server.url}  open it to watch the flight and interfere: draw a no-fly zone, place a target, "
          f"pause, return home", flush=True)


async def _linger(seconds: float) -> None:
    """Keep broker, vehicle, agent and console up after the flight: until ``seconds`` pass or Ctrl-C."""
    import signal

    if seconds <= 0:
        return
    print(f"console  the flight is over; everything stays up for {seconds:g} s so you can look around "
          f"(Ctrl-C to end now and write the report)", flush=True)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    loop.add_signal_handler(signal.SIGINT, stop.set)
    try:
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(seconds):
                await stop.wait()
    finally:
        loop.remove_signal_handler(signal.SIGINT)


def _packaged_mission() -> Path:
    from importlib import resources
    return Path(str(resources.files("umca.config").joinpath("missions", DEFAULT_MISSION)))


async def _broker(stack: contextlib.AsyncExitStack, args: argparse.Namespace) -> tuple[str, int]:
    if args.mqtt_host:
        return args.mqtt_host, args.mqtt_port
    from umca.sitl_scripts.broker import embedded_broker
    host, port = await stack.enter_async_context(embedded_broker())
    print(f"broker   embedded MQTT broker on {host}:{port}")
    return host, port


async def _send(operator: Operator, event: dict[str, Any], timeout: float = 20.0) -> dict[str, Any]:
    operator.sent_at[event["id"]] = time.monotonic()
    await operator.observer.publish(json.dumps(event).encode())
    try:
        reply = await operator.observer.wait_for(lambda: operator.replies.get(event["id"]), timeout, "a reply")
    except AssertionError:
        raise DemoError(f"no reply to {event['type']} within {timeout:g} s (see agent.log)") from None
    dropped = f", dropped {reply['dropped']}" if reply.get("dropped") else ""
    print(f"operator {event['type']:<16} -> {reply['result']} in {operator.latency_ms(event['id']):.0f} ms{dropped}"
          + (f" ({reply['reason']})" if reply.get("reason") else ""))
    return reply


def _status_line(operator: Operator) -> str:
    s = operator.status
    p = operator.progress()
    pos = s.get("position") or {}
    battery = (s.get("battery") or {}).get("remaining")
    where = (f"({pos.get('x_m', 0):6.0f},{pos.get('y_m', 0):6.0f}) alt {pos.get('rel_alt_m', 0):4.0f} m" if pos
             else "no position")
    done = ",".join(p.get("done", [])) or "-"
    pending = ",".join(p.get("pending_targets", [])) or "-"
    bat = f"{battery:.0%}" if isinstance(battery, float) else "?"
    return (f"status   {p.get('phase', 'starting'):<9} {s.get('mode')!s:<17} {where}  battery {bat:>4}  "
            f"item {p.get('current_item')}/{p.get('items')}  done {done}  pending {pending}")


async def _operate(operator: Operator, script: _Script, agent: AgentProcess, args: argparse.Namespace) -> bool:
    """Fly the mission as an operator would, injecting the three events of the paper's dynamic runs."""
    deadline = time.monotonic() + args.timeout
    last_line = 0.0
    while time.monotonic() < deadline:
        if agent.exited is not None:
            raise DemoError(f"the agent exited with code {agent.exited} (see agent.log)")
        await operator.next_message(0.5)
        if time.monotonic() - last_line >= 1.0 and operator.status:
            print(_status_line(operator), flush=True)
            last_line = time.monotonic()
        progress = operator.progress()
        if progress.get("phase") == "finished":
            if (operator.status.get("armed") is False) or time.monotonic() > deadline - 5:
                print(_status_line(operator))
                return True
            continue
        event = script.next_event(operator)
        if event is not None:
            await _send(operator, event)
    return False


class _Script:
    """The operator: a new target after the first stop, a zone across the route ahead after the
    second, a priority change after the third, and a survey to photograph after the fourth."""

    def __init__(self, spec) -> None:  # type: ignore[no-untyped-def]
        self.spec = spec
        self.step = 0
        self.added_targets: list[dict[str, Any]] = []
        self.added_area: dict[str, Any] | None = None

    def mission_now(self):  # type: ignore[no-untyped-def]
        """The mission with the targets the operator added (for the report's map)."""
        import dataclasses

        from umca.modules.geodesy import LocalFrame
        from umca.modules.mission_schema import parse_area, parse_target
        frame = LocalFrame(self.spec.origin)
        extra = tuple(parse_target(t, "target", frame) for t in self.added_targets)
        areas = (parse_area(self.added_area, "area", frame),) if self.added_area is not None else ()
        return dataclasses.replace(self.spec, targets=self.spec.targets + extra, areas=self.spec.areas + areas)

    def next_event(self, observer: Operator) -> dict[str, Any] | None:
        done = observer.progress().get("done", [])
        phase = observer.progress().get("phase")
        if phase != "airborne" or not observer.plans:
            return None
        plan = observer.plans[-1]
        if self.step == 0 and len(done) >= 1:
            self.step = 1
            target = {"id": "T-new", "at": self._free_point(plan), "task": "photo", "priority": 0}
            self.added_targets.append(target)
            return contract.envelope("demo-new-target", "add_target", target=target)
        if self.step == 1 and len(done) >= 2:
            zone = self._zone_ahead(plan, observer)
            if zone is None:
                return None
            self.step = 2
            return contract.envelope("demo-no-fly-zone", "add_no_fly_zone", zone=zone)
        if self.step == 2 and len(done) >= 3:
            pending = observer.progress().get("pending_targets", [])
            if not pending:
                self.step = 3
                return None
            self.step = 3
            return contract.envelope("demo-priority", "set_priority", priorities={pending[-1]: 10})
        if self.step == 3 and len(done) >= 4:
            self.step = 4
            area = self._survey_beside(plan)
            if area is None:
                return None
            self.added_area = area
            return contract.envelope("demo-survey", "add_area", area=area)
        return None

    def _survey_beside(self, plan: dict[str, Any]) -> dict[str, Any] | None:
        """A 100 x 70 m survey with the simulator's camera, beside a leg of the route, clear of
        every keep-out and stop (30 m of room)."""
        import shapely
        shapes = [shapely.Polygon(o.polygon) for o in self.spec.obstacles]
        shapes += [shapely.Polygon(z.polygon) for z in self.spec.no_fly_zones]
        shapes += [shapely.Point(p) for p in [self.spec.home, *(w.at for w in self.spec.waypoints),
                                              *(t.at for t in self.spec.targets)]]
        blocked = shapely.union_all([s.buffer(self.spec.safety_margin_m + 30) for s in shapes])
        for leg in plan.get("route", {}).get("legs", []):
            path = leg.get("path", [])
            if len(path) < 2:
                continue
            (ax, ay), (bx, by) = path[0], path[-1]
            mx, my = (ax + bx) / 2, (ay + by) / 2
            dx, dy = bx - ax, by - ay
            norm = max((dx * dx + dy * dy) ** 0.5, 1e-6)
            for offset in (110, -110, 160, -160):
                cx, cy = mx - dy / norm * offset, my + dx / norm * offset
                box = shapely.box(cx - 50, cy - 35, cx + 50, cy + 35)
                if not box.intersects(blocked):
                    corners = [[round(x, 1), round(y, 1)] for x, y in list(box.exterior.coords)[:-1]]
                    return {"id": "S-demo", "type": "survey", "polygon": corners, "altitude": 40,
                            "camera": {"sensor_width": 13.2, "sensor_height": 8.8, "focal_length": 8.8,
                                       "image_width": 5472, "image_height": 3648}}
        return None

    def _free_point(self, plan: dict[str, Any]) -> list[float]:
        """A target off the current route, clear of every keep-out: beside the longest leg ahead."""
        import shapely
        legs = plan.get("route", {}).get("legs", [])
        keepouts = [shapely.Polygon(o.polygon).buffer(self.spec.safety_margin_m + 10) for o in self.spec.obstacles]
        keepouts += [shapely.Polygon(z.polygon).buffer(self.spec.safety_margin_m + 10) for z in self.spec.no_fly_zones]
        blocked = shapely.union_all(keepouts) if keepouts else shapely.Polygon()
        for leg in sorted(legs, key=lambda g: -len(g.get("path", []))) + legs:
            path = leg.get("path", [])
            if len(path) < 2:
                continue
            (ax, ay), (bx, by) = path[0], path[-1]
            mx, my = (ax + bx) / 2, (ay + by) / 2
            dx, dy = bx - ax, by - ay
            norm = max((dx * dx + dy * dy) ** 0.5, 1e-6)
            for offset in (40, -40, 70, -70):
                p = (mx - dy / norm * offset, my + dx / norm * offset)
                if not blocked.contains(shapely.Point(p)):
                    return [round(p[0], 1), round(p[1], 1)]
        return [self.spec.home[0] + 30.0, self.spec.home[1] + 30.0]

    def _zone_ahead(self, plan: dict[str, Any], observer: Operator) -> dict[str, Any] | None:
        """A zone across the next leg the vehicle will fly (not the one it is on: fair warning)."""
        import shapely

        from umca.modules.scenarios import zone_across
        legs = [leg for leg in plan.get("route", {}).get("legs", []) if len(leg.get("path", [])) >= 2]
        stops = {w.id: w.at for w in self.spec.waypoints} | {t.id: t.at for t in self.spec.targets}
        pos = observer.status.get("position") or {}
        vehicle = shapely.Point(pos.get("x_m", 0.0), pos.get("y_m", 0.0))
        for leg in legs[1:]:
            a, b = leg["path"][0], leg["path"][-1]
            length = ((b[0] - a[0]) ** 2 + (b[1] - a[1]) ** 2) ** 0.5
            if length < 60:
                continue
            zone = zone_across(self.spec, tuple(a), tuple(b), "Z-new", half_width_m=20.0, half_length_m=8.0)
            poly = shapely.Polygon(zone.polygon).buffer(self.spec.safety_margin_m + 5)
            if (any(poly.contains(shapely.Point(p)) for p in stops.values())
                    or poly.contains(shapely.Point(self.spec.home))):
                continue
            if poly.distance(vehicle) < 60.0:  # across the route ahead, not on top of the vehicle
                continue
            return {"id": zone.id, "polygon": [[round(x, 1), round(y, 1)] for x, y in zone.polygon]}
        return None


def _area_coverage(spec, zones, events):  # type: ignore[no-untyped-def]
    """Each area's share of its surveyable part the photos' footprints cover, and its coverage as
    planned in the final world (for the map)."""
    import dataclasses

    from umca.modules.coverage import CoverageFailure, covered_fraction, plan_area, surveyable
    from umca.modules.routing import world_of
    world = world_of(dataclasses.replace(spec, no_fly_zones=tuple(zones)))
    footprints = [e["footprint"] for e in events if e["ev"] == "photo" and "footprint" in e]
    covered, coverages = {}, {}
    for area in spec.areas:
        try:
            coverages[area.id] = plan_area(area, world, altitude_m=spec.cruise_altitude_m)
        except CoverageFailure:
            continue
        covered[area.id] = covered_fraction(footprints, surveyable(coverages[area.id], world))
    return covered, coverages


def _report(out: Path, spec, observer: Operator, trace_path: Path | None, completed: bool) -> int:  # type: ignore[no-untyped-def]
    import shapely

    from umca.ground.render import render_map
    from umca.modules.geodesy import LocalFrame
    from umca.modules.mission import NoFlyZone
    from umca.sitl_scripts.sim.trace import read_trace

    events = read_trace(str(trace_path)) if trace_path and trace_path.exists() else []
    frame = LocalFrame(spec.origin)
    track = [frame.to_local(e["lat"], e["lon"]) for e in events if e["ev"] == "track" and e.get("alt", 0) > 0.5]
    zones = [NoFlyZone(z.id, z.polygon) for z in spec.no_fly_zones]
    for plan in observer.plans:
        for z in plan.get("zones", []):
            if z["id"] not in {q.id for q in zones}:
                zones.append(NoFlyZone(z["id"], tuple(tuple(p) for p in z["polygon"])))
    entered = sorted({z.id for z in zones for p in track if shapely.Polygon(z.polygon).contains(shapely.Point(p))})
    breaches = [e for e in events if e["ev"] == "fence_breach"]
    photos = [e for e in events if e["ev"] in ("photo", "video", "drop", "roi", "servo")]
    complete = any(e["ev"] == "mission_complete" for e in events)
    landed_home = any(e["ev"] == "landed" and math.hypot(*frame.to_local(e["lat"], e["lon"])) < 10 for e in events)
    dropped = set()
    for reply in observer.replies.values():
        dropped |= set(reply.get("dropped") or {})
    actions = [frame.to_local(e["lat"], e["lon"]) for e in photos if "lat" in e]
    actions += [frame.to_local(*e["roi"][:2]) for e in events if e["ev"] == "roi" and e.get("roi")]
    serviced = {t.id for t in spec.targets if any(math.dist(t.at, p) < 5.0 for p in actions)}
    missed = sorted({t.id for t in spec.targets} - serviced - dropped)
    covered, coverages = _area_coverage(spec, zones, events)
    short = sorted(a for a, share in covered.items() if share < 0.98)
    ok = completed and complete and not entered and not breaches and not missed and not short

    from umca.modules.routing import Leg, Route
    routes = []
    for plan in observer.plans:
        legs = tuple(Leg(leg["to"], tuple(tuple(p) for p in leg["path"]), 0.0)
                     for leg in plan.get("route", {}).get("legs", []))
        if legs:
            routes.append(Route(legs[0].path[0], tuple(plan["route"]["order"]), legs, plan["route"]["length_m"], True))
    extra = [(z.id, z.polygon) for z in zones if z.id not in {q.id for q in spec.no_fly_zones}]
    if routes:
        render_map(out / "report.png", spec, routes[-1], earlier_routes=routes[:-1], track=track,
                   title=f"{spec.name}: {'COMPLETED' if ok else 'NOT COMPLETED'}", extra_zones=extra,
                   coverages=coverages, photos=[e["footprint"] for e in events if "footprint" in e])
    lines = [f"# UMCA demo: {spec.name}", "",
             f"Result: **{'mission completed, no zone entered' if ok else 'FAILED'}**", "",
             f"- mission complete in the vehicle's trace: {complete}; landed at home: {landed_home}",
             f"- zones entered by the flown track: {', '.join(entered) or 'none'}; fence breaches: {len(breaches)}",
             f"- targets serviced (task action within 5 m in the trace): {', '.join(sorted(serviced)) or 'none'}; "
             f"missed: {', '.join(missed) or 'none'}; dropped as unreachable: {', '.join(sorted(dropped)) or 'none'}",
             f"- plans published: {len(observer.plans)}; payload errors: {len(observer.errors)}",
             f"- task actions in the trace: {len(photos)} ({', '.join(sorted({e['ev'] for e in photos}))})",
             *(f"- {a}: the photos' footprints cover {100 * share:.1f} % of its surveyable area"
               for a, share in covered.items()),
             "", "## Operator events", "",
             "| event | result | reply latency (ms) | dropped | reason |", "|---|---|---|---|---|"]
    for event_id, reply in observer.replies.items():
        latency = observer.latency_ms(event_id)
        lines.append(f"| {event_id} | {reply['result']} | {latency:.0f} | {', '.join(reply.get('dropped', {}))} | "
                     f"{reply.get('reason') or ''} |")
    lines += ["", "## Plans", ""]
    for k, plan in enumerate(observer.plans, start=1):
        lines.append(f"{k}. {' '.join(plan.get('order', []))} — {plan.get('distance_m', 0):.0f} m, "
                     f"{plan.get('items', 0)} items")
    lines += ["", "![map](report.png)", ""]
    (out / "report.md").write_text("\n".join(lines))
    print(f"report   {out / 'report.md'}, {out / 'report.png'}")
    print(f"result   {'OK: mission completed, no zone entered' if ok else 'FAILED'}")
    return 0 if ok else 1
