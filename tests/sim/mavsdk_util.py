"""MAVSDK 4 helpers for the simulator tests: plugin bundle, stream requests, item builders."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.action import ActionError
from mavsdk.plugins.mavlink_direct import MavlinkMessage
from mavsdk.plugins.mission_raw import MissionItem

HOME = (47.397742, 8.545594, 488.0)
# ArduPilot streams nothing until asked (notes section 7.1): what the agent must request
STREAM_IDS = (1, 24, 30, 32, 33, 42, 147, 242, 245)


class Drone:
    """The MAVSDK plugins a test needs, made once per connected system."""

    def __init__(self, system) -> None:
        self.system = system
        self.telemetry = TelemetryAsync(system)
        self.mission_raw = MissionRawAsync(system)
        self.action = ActionAsync(system)
        self.param = ParamAsync(system)
        self.direct = MavlinkDirectAsync(system)

    async def command_long(self, command: int, *params: float) -> int:
        fields = {"target_system": 1, "target_component": 1, "command": command,
                  "confirmation": 0}
        for i, p in enumerate((*params, 0, 0, 0, 0, 0, 0, 0)[:7], start=1):
            fields[f"param{i}"] = p
        ack = await self.direct.send_command(MavlinkMessage(
            message_name="COMMAND_LONG", system_id=245, component_id=190, target_system_id=1,
            target_component_id=1, fields_json=json.dumps(fields)))
        return json.loads(ack.fields_json)["result"]

    async def arm_and_take_off(self, altitude: float = 10.0, timeout: float = 15.0) -> None:
        """ArduPilot's recipe with the retries a real one needs: arm may fail once, and the
        take-off is refused for a few seconds after arming (notes 7.11)."""
        await self.action.set_takeoff_altitude(altitude)
        async with asyncio.timeout(timeout):
            for call in (self.action.arm, self.action.takeoff):
                while True:
                    try:
                        await call()
                        break
                    except ActionError:
                        await asyncio.sleep(0.05)
            await self.wait_altitude(altitude - 2.0, timeout)

    async def arm(self, timeout: float = 10.0) -> None:
        """Arm, retrying while the vehicle refuses (estimate not ready, notes 7.5/7.11)."""
        async with asyncio.timeout(timeout):
            while True:
                try:
                    return await self.action.arm()
                except ActionError:
                    await asyncio.sleep(0.05)

    async def request_streams(self, hz: float = 4.0) -> None:
        for msgid in STREAM_IDS:
            assert await self.command_long(511, msgid, 1e6 / hz) == 0

    async def wait_healthy(self, timeout: float = 15.0) -> None:
        async def wait():
            async for h in self.telemetry.subscribe_health():
                if h.is_global_position_ok and h.is_home_position_ok and h.is_armable:
                    return

        await asyncio.wait_for(wait(), timeout)

    async def wait_disarmed(self, timeout: float) -> None:
        async def wait():
            async for armed in self.telemetry.subscribe_armed():
                if not armed:
                    return

        await asyncio.wait_for(wait(), timeout)

    async def wait_altitude(self, above: float, timeout: float) -> None:
        async def wait():
            async for pos in self.telemetry.subscribe_position():
                if pos.relative_altitude_m >= above:
                    return

        await asyncio.wait_for(wait(), timeout)


@contextlib.asynccontextmanager
async def connect(sim, timeout: float = 10.0):
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(sim.connection_url)
        system = await mavsdk.first_autopilot(timeout_s=timeout)
        yield Drone(system)


def offset(north: float, east: float, home=HOME) -> tuple[float, float]:
    lat = home[0] + math.degrees(north / 6378137.0)
    lon = home[1] + math.degrees(east / (6378137.0 * math.cos(math.radians(home[0]))))
    return lat, lon


def item(seq: int, command: int = 16, north: float = 0.0, east: float = 0.0, alt: float = 20.0,
         frame: int = 6, params=(0.0, 0.0, 0.0, math.nan), current: int = 0,
         mission_type: int = 0, latlon: tuple[float, float] | None = None) -> MissionItem:
    lat, lon = latlon if latlon is not None else offset(north, east)
    if frame == 2:
        lat = lon = 0.0
    return MissionItem(seq=seq, frame=frame, command=command, current=current, autocontinue=1,
                       param1=params[0], param2=params[1], param3=params[2], param4=params[3],
                       x=round(lat * 1e7), y=round(lon * 1e7), z=alt,
                       mission_type=mission_type)


def ten_item_mission(flavour: str, leg: float = 40.0) -> list[MissionItem]:
    """A 10-item survey: takeoff, waypoints, a photo, a speed change, ROI, loiter; ArduPilot
    gets its home placeholder at seq 0 in front (11 items then)."""
    body = [
        dict(command=22, alt=20.0),
        dict(north=leg, east=0.0),
        dict(command=178, frame=2, params=(1.0, 8.0, -1.0, 0.0), alt=0.0),
        dict(north=leg, east=leg),
        dict(command=2000, frame=2, params=(0.0, 0.0, 1.0, 0.0), alt=0.0),
        dict(north=0.0, east=leg),
        # NaN only where ArduPilot allows it (param4 of waypoint/takeoff/land)
        dict(command=195, north=20.0, east=20.0, alt=0.0, params=(0.0, 0.0, 0.0, 0.0)),
        dict(north=-leg / 2, east=leg),
        dict(command=19, north=-leg / 2, east=0.0, params=(2.0, 0.0, 0.0, 0.0)),
        dict(north=0.0, east=0.0),
    ]
    items = []
    if flavour == "ardupilot":
        items.append(item(0, frame=0, alt=HOME[2], latlon=HOME[:2]))
    for kw in body:
        items.append(item(len(items), **kw))
    first = 1 if flavour == "ardupilot" else 0
    items[first] = item(first, **{**body[0], "current": 1})
    return items
