"""The vehicle adapter against the project's simulated vehicle (real MAVLink over UDP), and its small parts.

Each test would fail without the behaviour it names: battery percent taken as MAVSDK 4 gives it,
commands addressed to the discovered autopilot, streams asked for again when they stop, arming
that waits for the EKF and stops at a lasting refusal, uploads confirmed by the plan's identity,
fence parameters read and (on request) set.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
from collections.abc import AsyncIterator

import pytest
from mavsdk.plugins.telemetry import Battery

from umca.agent.errors import CommandRefused
from umca.agent.vehicle import (
    REQUESTED_STREAMS,
    HeartbeatWatch,
    PositionSample,
    Sample,
    StreamWatch,
    VehicleLink,
    _global_position,
    battery_sample,
    total_matches,
)
from umca.modules.trajectory import MissionItem
from umca.sitl_scripts.sim.harness import running_sim

# --- small parts ------------------------------------------------------------------------------

def test_battery_percent_is_0_to_100() -> None:
    """MAVSDK 4 reports 0..100: 1 % is 1 %, not 100 % (the old code guessed from the value)."""
    assert battery_sample(Battery(remaining_percent=1.0)).fraction == pytest.approx(0.01)
    assert battery_sample(Battery(remaining_percent=0.5)).fraction == pytest.approx(0.005)
    assert battery_sample(Battery(remaining_percent=87.0)).fraction == pytest.approx(0.87)
    assert math.isnan(battery_sample(Battery()).fraction)


def test_commands_go_to_the_discovered_autopilot() -> None:
    link = VehicleLink("udpin://0.0.0.0:1")
    link.target = (42, 1)
    message = link._message("COMMAND_LONG", {"command": 400})
    fields = json.loads(message.fields_json)
    assert (message.target_system_id, message.target_component_id) == (42, 1)
    assert (fields["target_system"], fields["target_component"]) == (42, 1)


def test_no_position_before_the_ekf_has_an_origin() -> None:
    """A real ArduCopter streams GLOBAL_POSITION_INT with lat = lon = 0 until its EKF has an
    origin; taken as a fix, it put the agent's position estimate thousands of km off for the first
    ~75 s of vehicle time (tests/sitl found it)."""
    class Message:
        def __init__(self, lat: int, lon: int) -> None:
            self.fields_json = json.dumps({"time_boot_ms": 1000, "lat": lat, "lon": lon, "relative_alt": 0,
                                           "vx": 0, "vy": 0, "vz": 0})

    assert _global_position(Message(0, 0)) is None
    sample = _global_position(Message(473977420, 85455940))
    assert sample is not None and sample.lat_deg == pytest.approx(47.397742)


@pytest.mark.parametrize(("reported", "ok"), [(10, True), (9, True), (0, True), (65535, True), (7, False)])
def test_total_not_reported_is_no_disagreement(reported: int, ok: bool) -> None:
    assert total_matches(reported, 10) is ok


def test_streams_are_due_after_a_reboot_a_link_return_and_a_silence() -> None:
    watch = StreamWatch(silence_s=3.0)
    assert watch.due(0.0)  # never asked
    watch.asked(0.0)
    for t in range(1, 10):
        watch.position(100.0 + t, float(t))
        watch.heartbeat(float(t))
    assert not watch.due(9.5)
    watch.position(2.0, 10.0)  # boot time went back: the autopilot rebooted, its rates are 0 again
    assert watch.due(10.0)
    watch.asked(10.0)
    assert not watch.due(10.5)
    for t in range(11, 16):  # heartbeats, but no positions: the streams stopped
        watch.heartbeat(float(t))
    assert watch.due(15.0)
    watch.asked(15.0)
    watch.link_back()
    assert watch.due(15.1)


def test_heartbeat_timeout_is_honoured() -> None:
    watch = HeartbeatWatch(timeout_s=10.0)
    watch.beat(0.0)
    assert not watch.check(9.0)  # MAVSDK's own 3 s would have declared it lost
    assert watch.check(10.5)
    assert not watch.check(11.0)  # reported once
    assert watch.beat(12.0)  # back


# --- against the simulated vehicle ------------------------------------------------------------

@contextlib.asynccontextmanager
async def linked(flavour: str, *, speedup: float = 10.0, extra_args: tuple[str, ...] = (),
                 **kwargs: object) -> AsyncIterator[tuple[VehicleLink, list[Sample]]]:
    async with running_sim(flavour=flavour, speedup=speedup, extra_args=extra_args) as sim, \
            VehicleLink(sim.connection_url, connect_timeout_s=10, **kwargs) as link:
        samples: list[Sample] = []
        task = asyncio.create_task(link.stream(samples.append))
        try:
            yield link, samples
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task


async def until(predicate, timeout_s: float, what: str) -> None:  # type: ignore[no-untyped-def]
    async with asyncio.timeout(timeout_s):
        while not predicate():
            await asyncio.sleep(0.05)


def positions(samples: list[Sample]) -> int:
    return sum(isinstance(s, PositionSample) for s in samples)


def three_items(home: tuple[float, float, float]) -> list[MissionItem]:
    lat, lon = round(home[0] * 1e7), round(home[1] * 1e7)
    return [MissionItem(0, 6, 22, 0.0, 0.0, 0.0, math.nan, lat, lon, 20.0),
            MissionItem(1, 6, 16, 0.0, 2.0, 0.0, math.nan, lat + 3000, lon, 20.0),
            MissionItem(2, 2, 178, 1.0, 8.0, -1.0, 0.0, 0, 0, 0.0)]


async def test_ardupilot_streams_are_requested_again_when_they_stop() -> None:
    """What an ArduPilot reboot does to the agent's link: every stream rate back to 0 (notes 7.1)."""
    async with linked("ardupilot") as (link, samples):
        await until(lambda: positions(samples) > 3, 10, "positions")
        for msg_id in REQUESTED_STREAMS.values():
            assert await link.command_long(511, msg_id, -1) == 0  # stream off, as after a reboot
        await asyncio.sleep(0.5)
        before = positions(samples)
        await until(lambda: positions(samples) > before + 5, 15, "positions again")


async def test_ardupilot_arming_waits_for_the_ekf_and_says_why() -> None:
    async with linked("ardupilot", speedup=1.0, extra_args=("--ekf-delay", "4")) as (link, _):
        seen: list[str] = []
        arming = asyncio.create_task(link.arm())
        while not arming.done():
            if link.waiting:
                seen.append(link.waiting)
            await asyncio.sleep(0.1)
        await arming
        assert any("Need Position Estimate" in w for w in seen), seen
        assert link.waiting is None
        await until(lambda: link.armed is True, 5, "armed")


async def test_a_lasting_refusal_ends_the_wait_at_once() -> None:
    async with linked("ardupilot", arm_deadline_s=60.0) as (link, _):
        await link.param.set_param_float("BATT_LOW_PCT", 200.0)  # every battery is now "below minimum"
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        with pytest.raises(CommandRefused, match="Battery below minimum"):
            await link.arm()
        assert loop.time() - t0 < 10


# PX4 (>= 1.14) names its plan in MISSION_ACK.opaque_id and MISSION_CURRENT.mission_id; ArduPilot
# sends neither (its MISSION_CURRENT fills seq/total/state/mode only), so its upload is read back.
@pytest.mark.parametrize(("flavour", "by"), [("ardupilot", "readback"), ("px4", "opaque_id")])
async def test_upload_is_confirmed_by_identity(flavour: str, by: str) -> None:
    async with linked(flavour) as (link, _):
        await until(lambda: link.home is not None, 10, "home")
        assert link.home is not None
        confirmation = await link.upload(three_items(link.home), [], resume=None, in_flight=False)
        assert confirmation.by == by
        assert (confirmation.mission_id is not None) == (by != "readback")


async def test_fence_parameters_are_read_and_can_be_enabled() -> None:
    async with linked("ardupilot") as (link, _):
        assert (link.fence.enforced, link.fence.why) == (False, "FENCE_ENABLE=0")
    async with linked("ardupilot", enable_fence=True) as (link, _):
        assert await link.param.get_param_int("FENCE_ENABLE") == 1
        assert link.fence.why != "FENCE_ENABLE=0"
    async with linked("px4") as (link, _):
        assert (link.fence.enforced, link.fence.why) == (True, "GF_ACTION=2")


async def test_commands_are_addressed_to_the_discovered_ids() -> None:
    async with linked("px4") as (link, _):
        assert link.target == (1, 1)


async def test_ardupilot_takes_off_in_guided_then_flies_the_mission() -> None:
    """Arm, GUIDED take-off by raw commands (MAV_RESULT seen, so refusals can be judged), then AUTO."""
    async with linked("ardupilot", speedup=10.0) as (link, samples):
        await until(lambda: link.home is not None, 10, "home")
        assert link.home is not None
        await link.upload(three_items(link.home), [], resume=None, in_flight=False)
        async with asyncio.timeout(60):
            await link.take_off_and_start(10.0)
        await until(lambda: any(isinstance(s, PositionSample) and s.rel_alt_m > 9 for s in samples), 10, "airborne")


def test_px4_gets_no_waypoint_acceptance_radius_it_cannot_meet() -> None:
    """Measured on PX4 SITL: a 0.5 m corner after a turn at cruise speed was overshot by 4 m and not
    reached for 45 s of vehicle time; PX4 uses the item's own radius for a multicopter."""
    from umca.agent.dialect import DIALECTS, PX4_MIN_ACCEPTANCE_M
    from umca.modules.mavlink_commands import NAV_WAYPOINT
    from umca.modules.trajectory import MissionItem

    corner = MissionItem(0, 6, NAV_WAYPOINT, 0.0, 0.5, 0.0, float("nan"), 473977420, 85455940, 25.0)
    stop = MissionItem(1, 6, NAV_WAYPOINT, 1.0, 3.0, 0.0, float("nan"), 473977420, 85455940, 25.0)
    wire = DIALECTS["px4"].to_wire([corner, stop], (47.397742, 8.545594, 488.0), None)
    assert [w.param2 for w in wire] == [PX4_MIN_ACCEPTANCE_M, 3.0]
    ardupilot = DIALECTS["ardupilot"].to_wire([corner, stop], (47.397742, 8.545594, 488.0), None)
    assert [w.param2 for w in ardupilot[1:]] == [0.5, 3.0]  # ArduCopter ignores it (WPNAV_RADIUS)


def test_a_refusal_is_explained_by_the_autopilots_warning_not_an_info_that_came_after() -> None:
    """Measured on ArduCopter SITL: "Mode change to GUIDED failed: requires position" (WARNING), then
    "EKF3 IMU0 is using GPS" (INFO) before the agent looked; the agent said the take-off was refused
    because "EKF3 IMU0 is using GPS"."""
    from mavsdk.plugins.events import Event, LogLevel
    from mavsdk.plugins.telemetry import StatusText, StatusTextType

    link = VehicleLink("udpin://0.0.0.0:1")
    mark = link._text_count
    link._status_text(StatusText(StatusTextType.WARNING, "Mode change to GUIDED failed: requires position"))
    link._status_text(StatusText(StatusTextType.INFO, "EKF3 IMU0 is using GPS"))
    assert link._texts_since(mark) == ["Mode change to GUIDED failed: requires position"]
    assert link._words(mark, "FAILED").startswith("Mode change to GUIDED failed")
    mark = link._text_count
    link._status_text(StatusText(StatusTextType.INFO, "Arming motors"))
    assert link._texts_since(mark) == ["Arming motors"]  # nothing graver said: what was said
    mark = link._text_count
    link._event(Event(1, "Preflight Fail: heading estimate not stable", "", LogLevel.CRITICAL, "px4", "x"))
    link._event(Event(1, "Armed by external command", "", LogLevel.INFO, "px4", "y"))
    assert link._texts_since(mark) == ["Preflight Fail: heading estimate not stable"]
