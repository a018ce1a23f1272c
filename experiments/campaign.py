"""The campaign: seeded missions of the paper's Table 1 and the in-flight events of its dynamic runs.

Pure (no I/O): the same campaign name, run count and seed always give the same missions and the
same events. The events are designed against the optimal plan's estimated timeline, so that they
arrive while the stops they concern are still ahead: a new target after about a fifth of the
flight, a no-fly zone across a leg still to be flown, a priority change that raises the target
that would otherwise be serviced last. One zone in twelve is unsolvable on purpose (it covers a
waypoint still to be flown, and waypoints are the operator's route, never dropped), as the
paper's single no-fly-zone failure in twelve.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely

from umca.modules import contract
from umca.modules.domain import Domain
from umca.modules.mission import MissionSpec, NoFlyZone, Point, Target
from umca.modules.planning import Plan, PlanningFailure, VehicleSituation, plan_mission
from umca.modules.scenarios import BASIC, COMPLEX, DYNAMIC, ScenarioKind, random_mission, zone_across

CATEGORIES: tuple[ScenarioKind, ...] = (BASIC, COMPLEX, DYNAMIC)
PAPER_COUNTS = {"basic": 20, "complex": 20, "dynamic": 10}  # Table 1
ZONES_PER_DYNAMIC = 12 / 10  # the paper: 12 no-fly-zone events in 10 dynamic missions
UNSOLVABLE_EVERY = 12  # ... of which one was unsolvable
CLIMB_M_S = 3.0  # rough take-off climb rate, for the event timeline only
SETTLE_S = 2.0  # per stop: braking, turning


@dataclass(frozen=True, slots=True)
class CampaignEvent:
    """One operator event, sent ``t_s`` simulated seconds after take-off."""

    t_s: float
    payload: dict[str, Any]
    solvable: bool = True
    note: str = ""  # why it was designed so (named in failures)

    @property
    def type(self) -> str:
        return str(self.payload["type"])

    @property
    def id(self) -> str:
        return str(self.payload["id"])


@dataclass(frozen=True, slots=True)
class MissionCase:
    """One mission of the campaign, with its events (empty unless dynamic)."""

    id: str
    category: str
    seed: int
    spec: MissionSpec
    events: tuple[CampaignEvent, ...] = ()
    feasible: bool = True  # every event solvable
    infeasible_why: str = ""
    optimum_m: float | None = None  # exact optimum of the mission as given (none for dynamic ones)
    distance_m: float | None = None  # the paper's distance sorting on the same mission
    notes: dict[str, Any] = field(default_factory=dict)


def category_counts(runs: int) -> dict[str, int]:
    """Table 1's proportions (2 : 2 : 1) for ``runs`` missions; exactly Table 1 for 50."""
    base = {k: runs * n // 50 for k, n in PAPER_COUNTS.items()}
    order = ["basic", "complex", "dynamic"]
    k = 0
    while sum(base.values()) < runs:  # the remainder, round robin
        base[order[k % 3]] += 1
        k += 1
    return base


def build_campaign(runs: int, seed: int, domain: Domain) -> list[MissionCase]:
    """All the missions of a campaign, in a stable order."""
    counts = category_counts(runs)
    cases: list[MissionCase] = []
    zone_counter = 0
    for kind in CATEGORIES:
        for i in range(counts[kind.name]):
            mission_seed = _mission_seed(seed, kind.name, i)
            spec = random_mission(kind, mission_seed)
            spec = dataclasses.replace(spec, name=f"{kind.name}-{i:04d}")
            case_id = f"{kind.name}-{i:04d}"
            if kind is DYNAMIC:
                n_zones = _zones_for(i)
                unsolvable = [(zone_counter + z) % UNSOLVABLE_EVERY == UNSOLVABLE_EVERY - 1 for z in range(n_zones)]
                zone_counter += n_zones
                cases.append(_dynamic_case(case_id, mission_seed, spec, domain, unsolvable))
            else:
                optimum, distance = _lengths(spec, domain)
                cases.append(
                    MissionCase(case_id, kind.name, mission_seed, spec, optimum_m=optimum, distance_m=distance)
                )
    return cases


def table1_subset(cases: list[MissionCase]) -> list[MissionCase]:
    """The paper's 50 missions inside any campaign: the first 20 basic, 20 complex and 10 dynamic
    (mission seeds depend on the index only, so these are the ``--campaign paper`` missions)."""
    return [c for c in cases if int(c.id.rsplit("-", 1)[1]) < PAPER_COUNTS[c.category]]


def _mission_seed(seed: int, category: str, index: int) -> int:
    """A stable per-mission seed (independent of the run count, so a larger campaign extends a smaller)."""
    return int(
        np.random.SeedSequence([seed, ["basic", "complex", "dynamic"].index(category), index]).generate_state(1)[0]
    )


def _zones_for(index: int) -> int:
    """1 or 2 zones so that every 10 dynamic missions carry 12 zones (missions 0 and 5 of each ten: 2)."""
    return 2 if index % 10 in (0, 5) else 1


def _lengths(spec: MissionSpec, domain: Domain) -> tuple[float | None, float | None]:
    try:
        optimum = plan_mission(spec, domain).route.length_m
        distance = plan_mission(spec, domain, ordering="distance").route.length_m
    except PlanningFailure:
        return None, None
    return optimum, distance


# --- the dynamic missions' events -------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _Timeline:
    """When the optimal plan reaches each stop (estimated), and where the vehicle is at a time."""

    plan: Plan
    arrival_s: dict[str, float]
    total_s: float

    def position_at(self, t_s: float) -> Point:
        speed = self.plan.spec.cruise_speed_m_s
        climb = self.plan.spec.cruise_altitude_m / CLIMB_M_S
        along = max(0.0, (t_s - climb) * speed)
        for leg in self.plan.route.legs:
            for a, b in zip(leg.path, leg.path[1:], strict=False):
                d = math.dist(a, b)
                if along <= d:
                    f = along / d if d else 0.0
                    return (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]))
                along -= d
        return self.plan.spec.home


def _timeline(plan: Plan) -> _Timeline:
    spec = plan.spec
    durations = {t.id: t.duration_s for t in spec.targets}
    t = spec.cruise_altitude_m / CLIMB_M_S
    arrival: dict[str, float] = {}
    for leg in plan.route.legs:
        t += leg.length_m / spec.cruise_speed_m_s + SETTLE_S
        arrival[leg.to] = t
        t += durations.get(leg.to, 0.0)
    return _Timeline(plan, arrival, t)


def _dynamic_case(case_id: str, seed: int, spec: MissionSpec, domain: Domain, unsolvable: list[bool]) -> MissionCase:
    rng = np.random.default_rng(seed ^ 0x5EED)
    plan = plan_mission(spec, domain)
    line = _timeline(plan)
    events: list[CampaignEvent] = []
    new_target = _new_target(spec, rng, f"T{len(spec.targets) + 1}")
    t_target = round(0.2 * line.total_s, 1)
    events.append(
        CampaignEvent(
            t_target,
            {"type": "add_target", "target": _target_dict(new_target)},
            note=f"new target {new_target.id} at {list(new_target.at)}",
        )
    )
    world = dataclasses.replace(spec, targets=(*spec.targets, new_target))
    t_zone = t_target
    for k, bad in enumerate(unsolvable):
        t_zone = round(t_zone + max(15.0, 0.15 * line.total_s), 1)
        zone_id = f"Z{k + 1}"
        made = (
            _unsolvable_zone(world, line, t_zone, zone_id)
            if bad
            else _solvable_zone(world, line, t_zone, zone_id, domain)
        )
        if made is None:
            continue
        zone, note = made
        events.append(
            CampaignEvent(t_zone, {"type": "add_no_fly_zone", "zone": _zone_dict(zone)}, solvable=not bad, note=note)
        )
        if not bad:
            world = dataclasses.replace(world, no_fly_zones=(*world.no_fly_zones, zone))
    priority = _priority_change(line, t_zone)
    if priority is not None:
        events.append(priority)
    events.sort(key=lambda e: e.t_s)
    events = [
        dataclasses.replace(e, payload={"v": contract.PAYLOAD_VERSION, "id": f"{case_id}-e{k + 1}-{e.type}",
                                        **e.payload})
        for k, e in enumerate(events)
    ]
    bad_notes = [e.note for e in events if not e.solvable]
    return MissionCase(
        case_id,
        "dynamic",
        seed,
        spec,
        tuple(events),
        feasible=not bad_notes,
        infeasible_why="; ".join(bad_notes),
        notes={"estimated_flight_s": round(line.total_s, 1)},
    )


def _keepout_union(spec: MissionSpec, grow_m: float) -> shapely.Geometry:
    shapes = [shapely.Polygon(o.polygon).buffer(grow_m) for o in spec.obstacles]
    shapes += [shapely.Polygon(z.polygon).buffer(grow_m) for z in spec.no_fly_zones]
    return shapely.union_all(shapes) if shapes else shapely.Polygon()


def _new_target(spec: MissionSpec, rng: np.random.Generator, target_id: str) -> Target:
    """A photo target in free space, away from every stop and keep-out."""
    blocked = _keepout_union(spec, spec.safety_margin_m + 10)
    stops = [w.at for w in spec.waypoints] + [t.at for t in spec.targets] + [spec.home]
    for _ in range(2000):
        p = (round(float(rng.uniform(0, 550)), 1), round(float(rng.uniform(0, 550)), 1))
        if not blocked.contains(shapely.Point(p)) and min(math.dist(p, s) for s in stops) > 40:
            return Target(target_id, p, "photo")
    raise RuntimeError("no free point for a new target")  # not seen for the paper's sizes


def _solvable_zone(
    world: MissionSpec, line: _Timeline, t_s: float, zone_id: str, domain: Domain
) -> tuple[NoFlyZone, str] | None:
    """A zone across a leg the optimal plan flies after ``t_s`` (+20 s), clear of every stop, and
    checked solvable: the mission with it still plans from where the vehicle is expected to be."""
    here = line.position_at(t_s)
    stops = [w.at for w in world.waypoints] + [t.at for t in world.targets] + [world.home]
    start_of = {
        leg.to: line.arrival_s.get(prev, 0.0)
        for prev, leg in zip(("", *line.plan.route.order), line.plan.route.legs, strict=False)
    }
    for leg in line.plan.route.legs:
        if start_of.get(leg.to, 0.0) < t_s + 20 or len(leg.path) < 2:
            continue
        for a, b in zip(leg.path, leg.path[1:], strict=False):
            if math.dist(a, b) < 60:
                continue
            zone = zone_across(world, a, b, zone_id, half_width_m=20.0, half_length_m=8.0)
            grown = shapely.Polygon(zone.polygon).buffer(world.safety_margin_m + 5)
            if any(grown.contains(shapely.Point(p)) for p in stops) or grown.distance(shapely.Point(here)) < 60:
                continue
            done = frozenset(s for s, t in line.arrival_s.items() if t < t_s)
            trial = dataclasses.replace(world, no_fly_zones=(*world.no_fly_zones, zone))
            try:
                plan_mission(trial, domain, VehicleSituation(here, True, done))
            except PlanningFailure:
                continue
            return zone, f"zone {zone_id} across the leg to {leg.to}"
    return None


def _unsolvable_zone(world: MissionSpec, line: _Timeline, t_s: float, zone_id: str) -> tuple[NoFlyZone, str] | None:
    """A 30 m square over a waypoint still ahead: no safe plan can exist (waypoints are never dropped)."""
    here = line.position_at(t_s)
    for w in world.waypoints:
        if line.arrival_s.get(w.id, 0.0) < t_s + 30 or math.dist(w.at, here) < 80:
            continue
        x, y = w.at
        square = ((x - 15, y - 15), (x + 15, y - 15), (x + 15, y + 15), (x - 15, y + 15))
        zone = NoFlyZone(zone_id, tuple((round(px, 1), round(py, 1)) for px, py in square))
        return zone, f"unsolvable by design: zone {zone_id} covers waypoint {w.id}"
    return None


def _priority_change(line: _Timeline, after_s: float) -> CampaignEvent | None:
    """Raise the target the optimal plan would service last, while at least one other is still ahead."""
    targets = {t.id for t in line.plan.spec.targets}
    ahead = sorted((t, s) for s, t in line.arrival_s.items() if s in targets)
    if len(ahead) < 2:
        return None
    last_id = ahead[-1][1]
    t_s = round(min(after_s + max(15.0, 0.1 * line.total_s), ahead[-2][0] - 25.0), 1)
    if t_s <= 5:
        return None
    return CampaignEvent(
        t_s,
        {"type": "set_priority", "priorities": {last_id: 10}},
        note=f"{last_id} raised to priority 10 (serviced last in the optimal plan)",
    )


def _target_dict(t: Target) -> dict[str, Any]:
    return {"id": t.id, "at": list(t.at), "task": t.task, "priority": t.priority}


def _zone_dict(z: NoFlyZone) -> dict[str, Any]:
    return {"id": z.id, "polygon": [list(p) for p in z.polygon]}
