"""SAM: what the current situation means for the flight.

Given the world (EPM), the plan being flown, the vehicle's filtered state (USEM) and where the
vehicle is in the mission, SAM lists findings, each with a code a program can act on and a
sentence a pilot can read: a leg ahead blocked by a keep-out the plan did not know, the vehicle
inside a zone, not enough battery for the rest of the route and the way home plus a reserve, a
deviation from the route, stale telemetry.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Collection, Sequence
from dataclasses import dataclass

import shapely

from umca.modules.mission import MissionSpec, Point

DEVIATION_LIMIT_M = 25.0
BATTERY_RESERVE = 0.15  # fraction of the pack kept for contingencies


class Finding(enum.StrEnum):
    LEG_BLOCKED = "leg_blocked"
    INSIDE_ZONE = "inside_zone"
    BATTERY_LOW = "battery_insufficient"
    OFF_ROUTE = "off_route"
    STALE = "stale_telemetry"


@dataclass(frozen=True, slots=True)
class Observation:
    finding: Finding
    message: str
    subject: str | None = None


@dataclass(frozen=True, slots=True)
class Situation:
    observations: tuple[Observation, ...]

    def has(self, finding: Finding) -> bool:
        return any(o.finding is finding for o in self.observations)

    @property
    def nominal(self) -> bool:
        return not self.observations


def _keepouts(spec: MissionSpec) -> list[tuple[str, str, shapely.Polygon]]:
    out = [(o.id, "obstacle", shapely.Polygon(o.polygon)) for o in spec.blocking_obstacles()]
    out += [(z.id, "no-fly zone", shapely.Polygon(z.polygon)) for z in spec.no_fly_zones]
    return out


def assess(spec: MissionSpec, *, position: Point | None, remaining_path: Sequence[Point],
           remaining_m: float, battery_fraction: float | None, drain_per_s: float,
           telemetry_stale: bool, leg_from: Point | None = None, escaping: Sequence[str] = (),
           planned_around: Collection[str] = (), drain_source: str = "") -> Situation:
    """Findings for a vehicle at ``position`` with ``remaining_path`` (its polyline) still to fly.

    ``leg_from`` is where the current leg began (for the deviation); ``remaining_m`` is the rest of
    the route including the way home; ``drain_per_s`` the battery
    fraction used per second of flight (from USEM); ``escaping``: keep-outs the current plan is
    already leaving (no finding for being inside them); ``planned_around``: keep-outs the plan
    was built and validated against — its legs clear them, so only keep-outs the plan did not know
    can block the route ahead (a vehicle cutting a corner is a deviation, not a blocked leg);
    ``drain_source`` says where ``drain_per_s`` comes from (measured, or the rated endurance).
    """
    found: list[Observation] = []
    if telemetry_stale:
        found.append(Observation(Finding.STALE, "telemetry is stale: the vehicle state is unknown"))
    keepouts = _keepouts(spec)
    if position is not None:
        p = shapely.Point(position)
        for kid, kind, poly in keepouts:
            if kind == "no-fly zone" and kid not in escaping and poly.distance(p) < spec.safety_margin_m * 0.5:
                found.append(Observation(Finding.INSIDE_ZONE,
                                         f"vehicle inside (or at the edge of) no-fly zone {kid}", kid))
    path = [position, *remaining_path] if position is not None else list(remaining_path)
    if len(path) >= 2:
        line = shapely.LineString(path)
        for kid, kind, poly in keepouts:
            if kid in escaping or kid in planned_around:
                continue
            if line.distance(poly) < spec.safety_margin_m - 0.05:
                found.append(Observation(Finding.LEG_BLOCKED, f"the route ahead passes {kind} {kid}", kid))
    if position is not None and leg_from is not None and remaining_path:
        leg = (shapely.LineString([leg_from, remaining_path[0]]) if leg_from != remaining_path[0]
               else shapely.Point(leg_from))
        deviation = leg.distance(shapely.Point(position))
        if deviation > DEVIATION_LIMIT_M:
            found.append(Observation(Finding.OFF_ROUTE, f"{deviation:.0f} m off the planned route "
                                     f"(at {position[0]:.0f}, {position[1]:.0f}; "
                                     f"leg {leg_from[0]:.0f}, {leg_from[1]:.0f} -> "
                                     f"{remaining_path[0][0]:.0f}, {remaining_path[0][1]:.0f})"))
    if battery_fraction is not None and drain_per_s > 0 and spec.cruise_speed_m_s > 0:
        need = drain_per_s * (remaining_m / spec.cruise_speed_m_s) + BATTERY_RESERVE
        if need > battery_fraction and not math.isclose(need, battery_fraction):
            source = f", drain {drain_per_s * 60:.1%}/min {drain_source}" if drain_source else ""
            found.append(Observation(
                Finding.BATTERY_LOW,
                f"the battery cannot finish the mission: {battery_fraction:.0%} left, the rest of the route "
                f"needs {need:.0%} with the reserve{source}"))
    return Situation(tuple(found))
