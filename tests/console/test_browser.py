"""The operator console in a real headless Chromium, on a real broker, simulated vehicle and agent.

What the page shows is checked against the retained messages the agents published; the hands are
real mouse clicks on the map (a zone drawn vertex by vertex, a target placed), and what reaches
the broker is checked against docs/mqtt.md: the exact event, a fresh id, and the agent's reply
shown beside it on the page. Nothing is mocked.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import signal
from pathlib import Path
from typing import Any

import pytest
import shapely
from e2e.harness import ORIGIN, Flight, flight, progress

from umca.modules.mission_schema import parse_mission
from umca.sitl_scripts.broker import MosquittoBroker

from .support import (
    browser,
    draw_zone,
    events_of,
    field_shown,
    open_console,
    place_target,
    reply_shown,
    running_console,
    select_vehicle,
    stops_shown,
    zone_ahead,
)

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(150)]

SPEEDUP = 2.0  # slow enough that the vehicles are still flying while the page is operated
# A patrol of ~1.2 km at 8 m/s: two and a half minutes of vehicle time, over a minute of wall time.
PATROL: dict[str, Any] = {
    "version": 1, "name": "console-patrol", "origin": ORIGIN, "home": [0, 0], "cruise_altitude": 30,
    "cruise_speed": 8, "safety_margin": 5, "finish": "return_home",
    "waypoints": [{"id": "W1", "at": [100, 0]}, {"id": "W2", "at": [250, 50]}, {"id": "W3", "at": [300, 200]},
                  {"id": "W4", "at": [200, 300]}, {"id": "W5", "at": [50, 250]}],
    "targets": [{"id": "T1", "at": [180, 120], "task": "photo"}, {"id": "T2", "at": [320, 120], "task": "photo"},
                {"id": "T3", "at": [120, 260], "task": "inspect", "duration": 5}],
    "obstacles": [{"id": "O1", "polygon": [[150, 20], [190, 20], [190, 60], [150, 60]]},
                  {"id": "O3", "polygon": [[60, 140], [100, 140], [100, 180], [60, 180]]}],
}
# The second vehicle flies from a home 450 m north of the first: its own origin, its own frame.
NORTH = {"lat": ORIGIN["lat"] + 450 / 111_200, "lon": ORIGIN["lon"], "alt": ORIGIN["alt"]}
SURVEY: dict[str, Any] = {
    "version": 1, "name": "console-survey", "origin": NORTH, "home": [0, 0], "cruise_altitude": 30,
    "cruise_speed": 8, "safety_margin": 5, "finish": "return_home",
    "waypoints": [{"id": "S1", "at": [0, 120]}, {"id": "S2", "at": [260, 120]}, {"id": "S3", "at": [260, 0]}],
    "targets": [{"id": "P1", "at": [130, 60], "task": "photo"}],
}


def spec_of(mission: dict[str, Any]) -> Any:
    return parse_mission(json.loads(json.dumps(mission)))


async def wait_page(page: Any, expression: str, arg: Any = None, timeout_s: float = 20.0) -> Any:
    return await page.wait_for_function(expression, arg=arg, timeout=timeout_s * 1000)


async def new_event(f: Flight, kind: str, before: int, timeout_s: float = 10.0) -> dict[str, Any]:
    """The first event of ``kind`` on the vehicle's events topic after the first ``before`` of them."""
    await f.observer.wait_for(lambda: len(events_of(f.observer, kind)) > before, timeout_s, f"a {kind} event")
    return events_of(f.observer, kind)[before]


def assert_envelope(event: dict[str, Any], seen_ids: set[str]) -> None:
    """docs/mqtt.md: v 1, a fresh string id, the sender's time; the console adds nothing else."""
    assert event["v"] == 1
    assert isinstance(event["id"], str) and event["id"].startswith("console-") and event["id"] not in seen_ids
    assert isinstance(event["t"], float)
    seen_ids.add(event["id"])


async def route_avoids(page: Any, f: Flight, vehicle_id: str, zone_id: str, polygon: list[list[float]]) -> None:
    """The page has drawn a plan with the zone, and the route it draws keeps the margin from it."""
    await wait_page(page, "([v, z]) => !!document.querySelector(`#zones li[data-zone='${z}']`) || "
                          "(umcaConsole.state.vehicles.get(v).plan.zones || []).some((q) => q.id === z)",
                    [vehicle_id, zone_id])
    route = await page.evaluate("(v) => umcaConsole.route(v)", vehicle_id)
    assert len(route) >= 2
    zone = shapely.Polygon(polygon)
    assert shapely.LineString(route).distance(zone) >= 5.0 - 0.5, "the route drawn on the page enters the zone's margin"
    # ... and it is the agent's route: the same polyline as the retained plan's legs.
    legs = f.current_plan()["route"]["legs"]
    flown = [p for leg in legs for p in leg["path"]]
    assert math.dist(route[0], flown[0]) < 0.5 and math.dist(route[-1], flown[-1]) < 0.5


async def test_one_vehicle_shown_and_operated(tmp_path: Path, flights: list[Flight], chromium: str) -> None:
    spec = spec_of(PATROL)
    async with flight(tmp_path / "uav1", "px4", PATROL, speedup=SPEEDUP, registry=flights) as f:
        await f.wait_airborne(60)
        async with running_console(f.broker.host, f.broker.port, log_dir=tmp_path) as console, \
                browser(chromium) as context:
            page = await open_console(context, console.url)
            # --- what the page shows: the retained status and plan --------------------------------
            await page.wait_for_selector('.vehicle[data-vehicle="uav1"] [data-field="state"]:text-is("online")')
            await wait_page(page, "() => document.querySelectorAll('path.route-uav1').length === 1")
            status, plan = f.status(), f.current_plan()
            assert (await field_shown(page, "uav1", "mode")).startswith(status["mode"])
            assert (await field_shown(page, "uav1", "control")).startswith(status["control"]["by"])
            assert "%" in await field_shown(page, "uav1", "battery")
            assert "x " in await field_shown(page, "uav1", "position")
            # Mission control's phase, as the status names it ("flying the mission", ...).
            await wait_page(page, "() => document.querySelector('.vehicle[data-vehicle=\"uav1\"] "
                                  "[data-field=\"mission\"]').textContent.includes('flying the mission')")
            stops = await stops_shown(page, "uav1")
            assert set(stops) == {w["id"] for w in PATROL["waypoints"]} | {t["id"] for t in PATROL["targets"]}
            order = [s for s in plan["route"]["order"] if s != "home"]
            for stop_id, shown in stops.items():
                if shown["state"] == "pending":  # numbered in visiting order
                    assert shown["label"] == shown["order"] == str(order.index(stop_id) + 1)
                else:
                    assert shown["state"] == "done" and shown["label"] == "✓"
            assert await page.locator("path.obstacle-uav1").count() == 2
            assert await page.locator("path.margin-uav1").count() == 2  # each obstacle's safety margin
            assert page.script_errors == []

            seen: set[str] = set()
            # --- a target placed with a click and the small form -----------------------------------
            await select_vehicle(page, "uav1")
            await place_target(page, "uav1", (230.0, 170.0), "T-web", task="photo", priority="2", duration="3")
            event = await new_event(f, "add_target", 0)
            assert_envelope(event, seen)
            assert set(event) == {"v", "id", "t", "type", "target"}
            target = event["target"]
            assert target["id"] == "T-web" and target["task"] == "photo" and target["priority"] == 2
            assert target["duration"] == 3 and math.dist(target["at"], (230.0, 170.0)) < 2.0
            reply = await f.reply(event["id"])
            assert reply["result"] == "replanned"
            shown = await reply_shown(page, event["id"])
            assert shown["result"] == "replanned" and "agent" in shown["text"] and "round trip" in shown["text"]
            await page.wait_for_selector('.stop-label[data-stop="T-web"][data-state="pending"]')

            # --- a zone drawn vertex by vertex across a leg ahead -----------------------------------
            polygon = zone_ahead(spec, f.current_plan(), f.position(), "Z-web")
            assert polygon is not None, "no leg ahead to put a zone across"
            await draw_zone(page, "uav1", polygon, "Z-web")
            event = await new_event(f, "add_no_fly_zone", 0)
            assert_envelope(event, seen)
            assert set(event) == {"v", "id", "t", "type", "zone"} and event["zone"]["id"] == "Z-web"
            sent = event["zone"]["polygon"]
            assert len(sent) == 4 and all(math.dist(a, b) < 2.0 for a, b in zip(sent, polygon, strict=True))
            reply = await f.reply(event["id"])
            assert reply["result"] in ("replanned", "replanned_with_drops"), reply
            assert (await reply_shown(page, event["id"]))["result"] == reply["result"]
            await route_avoids(page, f, "uav1", "Z-web", sent)
            await page.wait_for_selector('#zones li[data-zone="Z-web"]')
            assert await page.locator("path.zone-uav1").count() == 1

            # --- a zone over a target: the agent drops it, the page crosses it out ------------------
            over_t2 = [(305.0, 105.0), (335.0, 105.0), (335.0, 135.0), (305.0, 135.0)]
            await draw_zone(page, "uav1", over_t2, "Z-t2")
            event = await new_event(f, "add_no_fly_zone", 1)
            reply = await f.reply(event["id"])
            assert reply["result"] == "replanned_with_drops" and "T2" in reply["dropped"], reply
            shown = await reply_shown(page, event["id"])
            assert shown["result"] == "replanned_with_drops" and "dropped T2" in shown["text"]
            await page.wait_for_selector('.stop-label[data-stop="T2"][data-state="dropped"]:text-is("✗")')
            await page.wait_for_selector('#targets tr[data-target="T2"] td.dropped')
            await page.click('#zones button[data-remove-zone="Z-t2"]')
            event = await new_event(f, "remove_no_fly_zone", 0)
            assert (await reply_shown(page, event["id"]))["result"] == "replanned"
            await page.wait_for_selector('.stop-label[data-stop="T2"][data-state="pending"]')

            # --- a priority the agent refuses: the page shows the agent's reason --------------------
            await page.fill('#targets input[data-target="T1"]', "high")
            await page.click("#set-priority")
            event = await new_event(f, "set_priority", 0)
            assert_envelope(event, seen)
            assert event["priorities"] == {"T1": "high"}  # sent as typed: the agent is the judge
            shown = await reply_shown(page, event["id"])
            assert shown["result"] == "rejected" and "priorities.T1" in shown["text"]
            assert "rejected" in await page.inner_text("#action-result")
            await page.fill('#targets input[data-target="T1"]', "7")
            await page.click("#set-priority")
            event = await new_event(f, "set_priority", 1)
            assert event["priorities"] == {"T1": 7}
            assert (await reply_shown(page, event["id"]))["result"] in ("replanned", "replanned_with_drops")

            # --- remove the zone and the target -----------------------------------------------------
            await page.click('#zones button[data-remove-zone="Z-web"]')
            event = await new_event(f, "remove_no_fly_zone", 1)
            assert event["zone_id"] == "Z-web" and set(event) == {"v", "id", "t", "type", "zone_id"}
            assert (await reply_shown(page, event["id"]))["result"] == "replanned"
            await page.wait_for_selector('#zones li[data-zone="Z-web"]', state="detached")
            await page.click('#targets button[data-remove-target="T-web"]')
            event = await new_event(f, "remove_target", 0)
            assert event["target_id"] == "T-web"
            assert (await reply_shown(page, event["id"]))["result"] == "replanned"

            # --- pause, resume, and return home only after the confirmation -------------------------
            for button, kind in (("#pause", "pause"), ("#resume", "resume")):
                await page.click(button)
                event = await new_event(f, kind, 0)
                assert set(event) == {"v", "id", "t", "type"}
                assert (await reply_shown(page, event["id"]))["result"] == "accepted"
            await page.click("#return-home")
            await page.wait_for_selector("#confirm", state="visible")
            await page.click("#confirm-no")
            await asyncio.sleep(0.5)
            assert events_of(f.observer, "return_home") == []  # cancelled: nothing sent
            await page.click("#return-home")
            await page.click("#confirm-yes")
            event = await new_event(f, "return_home", 0)
            assert_envelope(event, seen)
            assert (await reply_shown(page, event["id"]))["result"] == "accepted"

            # --- the agent dies: the broker's last will shows the vehicle offline -------------------
            await f.stop_agent(signal.SIGKILL)
            await page.wait_for_selector('.vehicle.offline[data-vehicle="uav1"]', timeout=20_000)
            assert await field_shown(page, "uav1", "state") == "offline"
            await page.wait_for_selector("#offline-note", state="visible")  # events sent now would be lost
            await page.wait_for_selector('.vehicle-marker.offline[data-vehicle="uav1"]')
            assert page.script_errors == [], page.script_errors
            assert not (await page.locator(".log-row.error").count())


async def test_two_vehicles_on_one_broker(tmp_path: Path, flights: list[Flight], chromium: str) -> None:
    broker = MosquittoBroker()
    await broker.start()
    try:
        async with flight(tmp_path / "uav1", "px4", PATROL, speedup=SPEEDUP, registry=flights, broker=broker,
                          vehicle_id="uav1") as f1, \
                flight(tmp_path / "uav2", "px4", SURVEY, speedup=SPEEDUP, registry=flights, broker=broker,
                       vehicle_id="uav2", sim_args=("--home", f"{NORTH['lat']},{NORTH['lon']},{NORTH['alt']}")) as f2:
            await asyncio.gather(f1.wait_airborne(60), f2.wait_airborne(60))
            async with running_console(broker.host, broker.port, log_dir=tmp_path) as console, \
                    browser(chromium) as context:
                page = await open_console(context, console.url)
                await wait_page(page, "() => document.querySelectorAll('path.route-uav1, path.route-uav2').length == 2")
                # Both live: each card online, each marker moving.
                for vid in ("uav1", "uav2"):
                    await page.wait_for_selector(f'.vehicle[data-vehicle="{vid}"] [data-field="state"]'
                                                 ':text-is("online")')
                lengths = "() => [...umcaConsole.state.vehicles.values()].map((v) => v.track.length)"
                before = await page.evaluate(lengths)
                await wait_page(page, f"(n) => ({lengths})().every((k, i) => k > n[i] + 2)", before)
                # The second vehicle is drawn where it is: 450 m north of the first (its own frame).
                a = await page.evaluate("() => umcaConsole.toScreen('uav1', [0, 0])")
                b = await page.evaluate("() => umcaConsole.toScreen('uav2', [0, 0])")
                assert b["y"] < a["y"] - 50 and abs(b["x"] - a["x"]) < 3
                # A zone drawn for uav2 reaches uav2 only, as a valid add_no_fly_zone.
                polygon = zone_ahead(spec_of(SURVEY), f2.current_plan(), f2.position(), "Z-north")
                assert polygon is not None
                await select_vehicle(page, "uav2")
                await draw_zone(page, "uav2", polygon, "Z-north")
                event = await new_event(f2, "add_no_fly_zone", 0)
                assert event["v"] == 1 and event["id"].startswith("console-") and event["zone"]["id"] == "Z-north"
                sent = event["zone"]["polygon"]
                assert all(math.dist(p, q) < 2.0 for p, q in zip(sent, polygon, strict=True))  # uav2's frame
                reply = await f2.reply(event["id"])
                assert reply["result"] in ("replanned", "replanned_with_drops"), reply
                assert events_of(f1.observer, "add_no_fly_zone") == []
                assert (await reply_shown(page, event["id"]))["result"] == reply["result"]
                await route_avoids(page, f2, "uav2", "Z-north", sent)
                assert await page.locator("path.zone-uav2").count() == 1
                assert await page.locator("path.zone-uav1").count() == 0
                assert progress(f1.status()).get("phase") == "airborne"
                assert page.script_errors == [], page.script_errors
                # The README's picture: UMCA_CONSOLE_SCREENSHOT=docs/console.png pytest tests/console -k two
                await page.screenshot(path=os.environ.get("UMCA_CONSOLE_SCREENSHOT") or str(tmp_path / "console.png"))
    finally:
        await broker.stop()
        broker.cleanup()


@contextlib.asynccontextmanager
async def tile_server() -> Any:
    """A tile server on loopback that answers every tile with the same small PNG and records the paths."""
    from importlib import resources

    from aiohttp import web

    png = resources.files("umca.ground.console").joinpath("static", "leaflet", "images", "layers.png").read_bytes()
    requested: list[str] = []

    async def tile(request: web.Request) -> web.Response:
        requested.append(request.path)
        return web.Response(body=png, content_type="image/png")

    app = web.Application()
    app.add_routes([web.get("/{z}/{x}/{y}.png", tile)])
    runner = web.AppRunner(app, access_log=None)
    await runner.setup()
    site = web.TCPSite(runner, "127.0.0.1", 0)
    await site.start()
    try:
        yield f"http://127.0.0.1:{runner.addresses[0][1]}/{{z}}/{{x}}/{{y}}.png", requested
    finally:
        await runner.cleanup()


def tile_of(lat: float, lon: float, zoom: int) -> str:
    n = 2 ** zoom
    y = (1 - math.asinh(math.tan(math.radians(lat))) / math.pi) / 2 * n
    return f"/{zoom}/{int((lon + 180) / 360 * n)}/{int(y)}.png"


async def test_password_tiles_and_a_vehicle_that_appears(tmp_path: Path, flights: list[Flight], chromium: str) -> None:
    """With UMCA_CONSOLE_PASSWORD the page asks for it; with --tiles each vehicle sits on the tile map
    where its mission frame puts it; a vehicle that comes online later appears live."""
    from umca.modules.geodesy import LocalFrame
    from umca.modules.mission import GeoPoint

    async with flight(tmp_path / "uav1", "px4", PATROL, speedup=SPEEDUP, registry=flights, start_agent=False) as f, \
            tile_server() as (tiles, requested), \
            running_console(f.broker.host, f.broker.port, "--tiles", tiles, "--tiles-attribution", "test tiles",
                            env={"UMCA_CONSOLE_PASSWORD": "s3cret"}, log_dir=tmp_path) as console, \
            browser(chromium) as context:
        page = await open_console(context, console.url)
        assert page.url.endswith("/login")
        await page.fill("input[name=password]", "wrong")
        await page.click("button[type=submit]")
        await page.wait_for_selector("#failed", state="visible")
        await page.fill("input[name=password]", "s3cret")
        await page.click("button[type=submit]")
        await page.wait_for_selector("#link:text-is('live')")
        await page.wait_for_selector("#no-vehicles", state="visible")
        await f.start_agent()
        await page.wait_for_selector('.vehicle[data-vehicle="uav1"] [data-field="state"]:text-is("online")',
                                     timeout=30_000)
        await page.wait_for_selector("#no-vehicles", state="hidden")
        await wait_page(page, "() => document.querySelectorAll('path.route-uav1').length === 1", timeout_s=30)
        await page.wait_for_selector('.vehicle-marker[data-vehicle="uav1"]', timeout=30_000)
        await page.click('.vehicle-marker[data-vehicle="uav1"]')
        assert await page.text_content("#hands-vehicle") == "uav1"
        # On the tile map: the tiles under the mission are fetched, and a local point is drawn where
        # the agent's own geodesy (WGS84 through ECEF) puts it.
        zoom = await page.evaluate("() => umcaConsole.map.getZoom()")
        await f.observer.wait_for(lambda: tile_of(ORIGIN["lat"], ORIGIN["lon"], zoom) in requested, 10, "the home tile")
        assert "test tiles" in await page.inner_text(".leaflet-control-attribution")
        lat, lon = LocalFrame(GeoPoint(ORIGIN["lat"], ORIGIN["lon"], ORIGIN["alt"])).to_geodetic((300.0, 200.0))
        drawn = await page.evaluate("() => umcaConsole.toScreen('uav1', [300, 200])")
        expected = await page.evaluate("""([lat, lon]) => {
            const p = umcaConsole.map.latLngToContainerPoint([lat, lon]);
            const box = umcaConsole.map.getContainer().getBoundingClientRect();
            return {x: box.left + p.x, y: box.top + p.y}; }""", [lat, lon])
        assert math.dist((drawn["x"], drawn["y"]), (expected["x"], expected["y"])) < 1.0
        assert [e for e in page.script_errors if "401" not in e] == []


HOSTILE = "<img src=x onerror=\"window.pwned=1\">"


async def test_hostile_payloads_are_shown_as_text_and_break_nothing(tmp_path: Path, mosquitto: MosquittoBroker,
                                                                    chromium: str) -> None:
    """Whatever a publisher puts on the broker, the page shows it as text and goes on: no markup
    from a payload is ever run, and a plan or status of the wrong shape draws what it can."""
    import aiomqtt

    bad_vehicle = f"evil{HOSTILE}"
    async with aiomqtt.Client(mosquitto.host, mosquitto.port) as client:
        await client.publish(f"umca/{bad_vehicle}/status", json.dumps({
            "v": 1, "state": "online", "mode": HOSTILE, "control": {"by": HOSTILE, "mode": 5},
            "battery": {"remaining": "full"}, "position": {"x_m": "a", "y_m": None, "course_deg": "<b>"},
            "progress": {"done": "W1", "dropped": [1], "pending_targets": 3, "mission": HOSTILE}}), retain=True)
        await client.publish(f"umca/{bad_vehicle}/plan", json.dumps({"v": 1, "plan": {
            "route": {"order": "W1", "legs": [None, 3, {"to": HOSTILE, "path": "nope"},
                                              {"to": "T1", "path": [[0, 0], [10, "x"], [20, 20]]}]},
            "zones": [None, {"id": HOSTILE, "polygon": [[0, 0], [30, 0], [30, 30]]}, {"id": "Z2", "polygon": 7}],
            "map": {"origin": {"lat": "x"}, "home": "here", "safety_margin_m": "wide", "obstacles": 5,
                    "targets": [None, {"id": HOSTILE, "at": [5, 5], "task": HOSTILE, "priority": HOSTILE}],
                    "waypoints": [{"id": "W1", "at": [1e400, 0]}]}}}).replace("Infinity", "1e308"), retain=True)
        async with running_console(mosquitto.host, mosquitto.port, log_dir=tmp_path) as console, \
                browser(chromium) as context:
            page = await open_console(context, console.url)
            await page.wait_for_selector(".vehicle")
            await client.publish(f"umca/{bad_vehicle}/events/reply", json.dumps(
                {"v": 1, "id": HOSTILE, "result": HOSTILE, "reason": HOSTILE, "handled_ms": "fast"}))
            await client.publish(f"umca/{bad_vehicle}/errors", json.dumps({"v": 1, "error": HOSTILE,
                                                                           "payload_excerpt": HOSTILE}))
            await client.publish(f"umca/{bad_vehicle}/events", b"\xff not json <script>window.pwned=1</script>")
            await client.publish(f"umca/{bad_vehicle}/status", b'{"v": 1, "state": "online", "mode": NaN}')
            await page.wait_for_selector(".log-row.error >> nth=2")
            assert await page.evaluate("() => window.pwned") is None
            assert await page.locator("#log img, #vehicles img, .leaflet-pane img, script:not([src])").count() == 0
            assert HOSTILE in await page.inner_text(".vehicle")
            assert HOSTILE in await page.inner_text("#log")
            assert await page.locator("path.zone").count() == 1  # the one zone with a polygon
            # Deleting the retained messages (empty payloads) removes the vehicle from the page.
            for suffix in ("plan", "status"):
                await client.publish(f"umca/{bad_vehicle}/{suffix}", b"", retain=True)
            await page.wait_for_selector("#no-vehicles", state="visible")
            assert await page.locator(".vehicle, path.zone, .stop-label").count() == 0
            assert page.script_errors == [], page.script_errors
