"""The simulated vehicle's vocabulary: MAVLink enums it reports, and the small values its parts share
(a fence zone, the item being flown, the camera, what waits to be sent)."""

from __future__ import annotations

from dataclasses import dataclass, field

from .geo import point_in_polygon

# MAV_LANDED_STATE
ON_GROUND, IN_AIR, TAKEOFF, LANDING = 1, 2, 3, 4
# MISSION_STATE
MS_NO_MISSION, MS_NOT_STARTED, MS_ACTIVE, MS_PAUSED, MS_COMPLETE = 1, 2, 3, 4, 5
# MAV_SEVERITY
CRITICAL, ERROR_SEV, WARNING, NOTICE, INFO = 2, 3, 4, 5, 6

G = 9.81
LAND_ALT_LOW = 10.0  # below this the landing descent slows to the land speed
SAG_RECOVERY_S = 10.0  # a take-off's voltage sag (--battery-sag) recovers over this long



@dataclass
class FenceZone:
    kind: str  # "exclusion" or "inclusion"
    polygon: list[tuple[float, float]] | None = None
    circle: tuple[float, float, float] | None = None  # x, y, radius

    def contains(self, x: float, y: float) -> bool:
        if self.polygon is not None:
            return point_in_polygon(x, y, self.polygon)
        cx, cy, r = self.circle  # type: ignore[misc]
        return (x - cx) ** 2 + (y - cy) ** 2 <= r * r


@dataclass
class Active:
    """The nav item being flown (a copy: ArduPilot keeps flying it after an upload)."""

    seq: int
    command: int
    target: tuple[float, float, float]
    hold_s: float = 0.0
    radius: float = 2.0
    arrived_at: float | None = None
    phase: str = ""  # RTL/land/takeoff phases
    implicit: bool = False  # PX4's climb before a mission that starts on the ground
    origin: tuple[float, float] | None = None  # where the leg to it starts (see _crossing_point)


@dataclass
class Camera:
    photos: int = 0
    interval_s: float = 0.0
    remaining: int = 0  # 0 with interval > 0: until stopped
    next_at: float = 0.0
    trigger_dist: float = 0.0
    last_trigger_xy: tuple[float, float] | None = None
    video: bool = False


@dataclass
class Outgoing:
    kind: str  # statustext | item_reached | mission_current | home
    args: tuple = field(default_factory=tuple)
