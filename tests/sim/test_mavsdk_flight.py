"""Unmodified MAVSDK 4 flies the simulated vehicle, in both flavours, over real UDP."""

from __future__ import annotations

import asyncio
import math
import time

import pytest

from umca.sitl_scripts.sim.harness import running_sim

from .mavsdk_util import HOME, connect, item, ten_item_mission

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(90)]
SPEEDUP = 30


def fence_across_route() -> list:
    """An exclusion square the survey's second leg crosses (north 40, east 10..20)."""
    corners = [(30, 10), (50, 10), (50, 20), (30, 20)]
    return [item(i, command=5002, north=n, east=e, alt=0.0, frame=5, params=(4, 0, 0, 0),
                 mission_type=1) for i, (n, e) in enumerate(corners)]


def same_items(a, b) -> bool:
    return [(i.seq, i.command, i.x, i.y, round(i.z, 2)) for i in a] == \
        [(i.seq, i.command, i.x, i.y, round(i.z, 2)) for i in b]


async def collect_progress(d, total_expected: int, timeout: float) -> list[int]:
    seen: list[int] = []

    async def watch():
        async for prog in d.mission_raw.subscribe_mission_progress():
            assert prog.total == total_expected
            if not seen or seen[-1] != prog.current:
                seen.append(prog.current)
            if prog.current == prog.total:
                return

    await asyncio.wait_for(watch(), timeout)
    return seen


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_mavsdk_flies_ten_item_mission_and_returns(flavour, tmp_path):
    trace = tmp_path / "trace.jsonl"
    async with running_sim(flavour=flavour, speedup=SPEEDUP, trace=trace) as sim, connect(sim) as d:
        assert int(await d.system.autopilot_type()) == (1 if flavour == "px4" else 2)
        if flavour == "ardupilot":
            await d.request_streams()  # streams are off until a client asks (notes 7.1)
        await d.wait_healthy()
        pos = await anext(d.telemetry.subscribe_position())
        assert math.isclose(pos.latitude_deg, HOME[0], abs_tol=1e-5)
        assert abs(pos.relative_altitude_m) < 0.5
        battery = await anext(d.telemetry.subscribe_battery())
        assert battery.remaining_percent > 90

        if flavour == "px4":  # warn only, so the breach is recorded and the flight goes on
            await d.param.set_param_int("GF_ACTION", 1)
            assert await d.param.get_param_int("GF_ACTION") == 1
        mission = ten_item_mission(flavour)
        await d.mission_raw.upload_mission(mission)
        await d.mission_raw.upload_geofence(fence_across_route())
        downloaded = await d.mission_raw.download_mission()
        fence = await d.mission_raw.download_geofence()
        if flavour == "ardupilot":  # seq 0 comes back as the vehicle's real home
            assert downloaded[0].command == 16 and abs(downloaded[0].x - mission[0].x) < 20
            assert same_items(downloaded[1:], mission[1:])
        else:
            assert same_items(downloaded, mission)
        assert same_items(fence, fence_across_route())

        t_flight = time.monotonic()
        if flavour == "ardupilot":  # arm -> GUIDED takeoff -> start (notes 7.2)
            await d.arm_and_take_off(10.0)
        else:
            await d.arm()
        progress = asyncio.create_task(collect_progress(d, len(mission), 30))
        await asyncio.sleep(0.05)
        await d.mission_raw.start_mission()
        seen = await progress
        first = 1 if flavour == "ardupilot" else 0
        assert seen[0] <= first + 1 and seen[-1] == len(mission)
        assert seen == sorted(seen)
        assert len(seen) >= len(mission) - first - 2  # item by item (DO items may merge)
        await d.action.return_to_launch()
        await d.wait_disarmed(30)
        flight_wall = time.monotonic() - t_flight
    print(f"{flavour}: mission + RTL flown in {flight_wall:.1f} s wall at {SPEEDUP}x")
    assert flight_wall < 12.0

    events = sim.events()
    reached = [e["seq"] for e in events if e["ev"] == "item_reached"]
    assert reached == list(range(first, len(mission)))
    photos = sim.events("photo")
    assert len(photos) == 1 and photos[0]["source"] == f"mission:{4 + first}"
    assert math.hypot(photos[0]["x"] - 40, photos[0]["y"] - 40) < 3  # taken at the corner
    assert len(sim.events("fence_breach")) == 1
    track = sim.events("track")
    assert max(e["alt"] for e in track) > 18 and track[-1]["alt"] < 0.2
    assert max(e["y"] for e in track) > 38 and max(e["x"] for e in track) > 38
    uploads = sim.events("upload")
    assert [(u["mission_type"], u["accepted"]) for u in uploads] == [(0, True), (1, True)]
    assert sim.events("end")


def line(flavour: str, points, current: int | None = None) -> list:
    items = [item(0, frame=0, alt=HOME[2], latlon=HOME[:2])] if flavour == "ardupilot" else []
    for n, e in points:
        items.append(item(len(items), north=n, east=e))
    mark = current if current is not None else (1 if flavour == "ardupilot" else 0)
    items[mark] = item(mark, north=points[mark - len(items) + len(points)][0],
                       east=points[mark - len(items) + len(points)][1], current=1)
    return items


def close_to(event, north, east, tol=3.0) -> bool:
    return math.hypot(event["y"] - north, event["x"] - east) < tol


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_in_flight_reupload_takes_effect_like_the_autopilot(flavour, tmp_path):
    old_pts = [(0, 0), (40, 0), (80, 0), (120, 0), (160, 0), (200, 0)]
    new_pts = [(0, 60), (40, 60), (80, 60), (120, 60)]
    args = ("--ekf-delay", "0.5")
    async with running_sim(flavour=flavour, speedup=SPEEDUP, trace=tmp_path / "t.jsonl",
                           extra_args=args) as sim, connect(sim) as d:
        if flavour == "ardupilot":
            await d.request_streams()
        await d.wait_healthy()
        first = 1 if flavour == "ardupilot" else 0
        old = line(flavour, [(0, 0), *old_pts[1:]])
        if flavour == "ardupilot":
            old[1] = item(1, command=22, alt=20.0, current=1)
        await d.mission_raw.upload_mission(old)
        if flavour == "ardupilot":
            await d.arm_and_take_off(10.0)
        else:
            await d.arm()
        await d.mission_raw.start_mission()

        async def wait_current(seq):
            async for prog in d.mission_raw.subscribe_mission_progress():
                if prog.current >= seq:
                    return prog.current

        await asyncio.wait_for(wait_current(first + 3), 20)  # flying towards (120, 0)
        # the client marks where to resume: new item 2 (PX4 honours current=1)
        new = line(flavour, new_pts, current=first + 2)
        await d.mission_raw.upload_mission(new)
        if flavour == "px4":
            # Promptly on at the marked item (not from 0); which item came first is the trace's word
            # below: a loaded machine's first MISSION_CURRENT here can already be 3 (CI, 2026-12-22).
            assert await asyncio.wait_for(wait_current(2), 5) >= 2
        else:
            # ArduPilot keeps flying the old item, then goes on in the new list; the client
            # must set the current item itself
            await asyncio.wait_for(wait_current(first + 4), 20)
            await d.mission_raw.set_current_mission_item(first + 2)
        await asyncio.wait_for(wait_current(len(new)), 30)

    events = sim.events()
    i_upload = max(i for i, e in enumerate(events) if e["ev"] == "upload")
    after = [e for e in events[i_upload:] if e["ev"] == "item_reached"]
    if flavour == "px4":
        assert after[0]["seq"] == 2 and close_to(after[0], *new_pts[2])
    else:
        assert after[0]["seq"] == first + 3 and close_to(after[0], *old_pts[3])
        resumed = [e for e in after if e["seq"] == first + 2]
        assert resumed and close_to(resumed[0], *new_pts[2])
    assert close_to(after[-1], *new_pts[-1])
