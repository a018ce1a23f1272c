"""The verdict on one run, from the simulator's ground-truth trace only (never the agent's word).

- completed: the trace has ``mission_complete``, the vehicle landed within 5 m of home and
  disarmed, every waypoint was flown past (a track sample within 5 m) and every target serviced;
- serviced: a target's task action (photo, video start, drop, ROI on it) within 5 m of it; in a
  real SITL's ground-station record (no camera, no servo), the track within 5 m of it;
- zone incursions: track samples inside any no-fly zone known at that time (in the mission, or
  sent before the sample), the zone grown by its safety margin less 1 m;
- flown length: the horizontal length of the airborne track;
- energy used: the simulated battery's charge (``battery_wh`` of the track samples) at the first
  sample less that at the last.

- areas: an area with a camera is covered by the union of the ground footprints of the photos
  the trace has (the simulator writes each one's), over its surveyable part (the area, holes left
  out, less every keep-out's margin, the zones sent in flight included); short of
  ``AREA_COVERED`` it is a failure, as is a photo taken inside a zone. A search without a camera is
  flown when the track passed every turning point of its pattern (within 5 m).

Obstacle proximity (track samples within the margin less 1 m of a blocking obstacle, and the
closest approach) is reported beside the verdict, not in it: the issue's criterion is the zones.

Every failure is named: which target, which waypoint, which zone, and when.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely

from umca.agent.dialect import DIALECTS
from umca.modules.coverage import CoverageFailure, covered_fraction, plan_area, surveyable
from umca.modules.geodesy import LocalFrame
from umca.modules.mission import MissionSpec, NoFlyZone, area_kind
from umca.modules.routing import world_of

SERVICE_RADIUS_M = 5.0
HOME_RADIUS_M = 5.0
WAYPOINT_RADIUS_M = 5.0
MARGIN_SLACK_M = 1.0
AREA_COVERED = 0.98  # of the surveyable area, from the photos: the worst case
SERVICE_EVENTS = {"photo": "photo", "video": "video", "drop": "drop", "inspect": "roi"}


@dataclass(frozen=True, slots=True)
class KnownZone:
    id: str
    polygon: tuple[tuple[float, float], ...]
    since_t: float  # vehicle seconds since boot (-inf: in the mission from the start)


@dataclass
class Verdict:
    completed: bool
    failure: str | None
    serviced: dict[str, float]  # target id -> first service time
    missed: list[str]
    incursions: dict[str, int]  # zone id -> track samples inside (grown by margin - 1 m)
    obstacle_incursions: dict[str, int]  # reported beside, not a failure: the criterion is the zones
    closest_obstacle_m: float | None
    flown_m: float
    commands: int | None
    landed_home: bool
    energy_wh: float | None = None  # drawn from the simulated battery over the flight (trace's battery_wh)
    notes: list[str] = field(default_factory=list)
    coverage: dict[str, float] = field(default_factory=dict)  # area id -> share of its surveyable part covered


def judge(
    trace: list[dict[str, Any]],
    spec: MissionSpec,
    zones: list[KnownZone],
    added_targets: list[dict[str, Any]],
    flavour: str,
) -> Verdict:
    """Judge a flight of ``spec`` plus the targets and zones the operator sent."""
    frame = LocalFrame(spec.origin)
    track = [e for e in trace if e["ev"] == "track"]
    xy = np.array([frame.to_local(e["lat"], e["lon"]) for e in track]) if track else np.zeros((0, 2))
    times = np.array([e["t"] for e in track])
    airborne = np.array([e.get("alt", 0.0) > 1.0 for e in track], dtype=bool)
    targets = [(t.id, t.at, t.task) for t in spec.targets]
    targets += [(t["id"], tuple(t["at"]), t["task"]) for t in added_targets]
    from_track = not any(e["ev"] in SERVICE_EVENTS.values() for e in trace) and any("speed" in e for e in track)
    serviced = _visited(track, frame, targets) if from_track else _serviced(trace, frame, targets)
    missed = [tid for tid, _, _ in targets if tid not in serviced]
    grow = spec.safety_margin_m - MARGIN_SLACK_M
    incursions = _inside(xy[airborne], times[airborne], [(z.id, z.polygon, z.since_t) for z in zones], grow)
    blocking = [(o.id, o.polygon, -math.inf) for o in spec.blocking_obstacles()]
    obstacle_incursions = _inside(xy[airborne], times[airborne], blocking, grow)
    closest = _closest(xy[airborne], [o.polygon for o in spec.blocking_obstacles()])
    flown = float(np.hypot(*np.diff(xy[airborne], axis=0).T).sum()) if airborne.sum() > 1 else 0.0
    landed = [e for e in trace if e["ev"] == "landed"]
    landed_home = (
        bool(landed) and math.dist(frame.to_local(landed[-1]["lat"], landed[-1]["lon"]), spec.home) <= HOME_RADIUS_M
    )
    disarmed = bool(track) and not track[-1].get("armed", True)
    complete = any(e["ev"] == "mission_complete" for e in trace)
    unvisited = [
        w.id for w in spec.waypoints if not len(xy) or float(np.hypot(*(xy - w.at).T).min()) > WAYPOINT_RADIUS_M
    ]
    reasons = []
    if not complete:
        reasons.append("no mission_complete in the trace")
    if not landed_home:
        reasons.append("did not land at home" if landed else "never landed")
    elif not disarmed:
        reasons.append("not disarmed at the end")
    if unvisited:
        reasons.append("waypoints not flown: " + ", ".join(unvisited))
    if missed:
        reasons.append("targets not serviced: " + ", ".join(missed))
    for zid, n in incursions.items():
        reasons.append(f"zone {zid} entered ({n} track samples inside its margin less 1 m)")
    coverage, area_reasons = _areas(trace, track, frame, spec, zones)
    reasons += area_reasons
    return Verdict(
        not reasons,
        "; ".join(reasons) or None,
        serviced,
        missed,
        incursions,
        obstacle_incursions,
        closest,
        flown,
        _commands(trace, flavour),
        landed_home,
        _energy_wh(track),
        ["targets judged serviced where the track came within 5 m (no camera or servo in this trace)"] if from_track
        else [],
        coverage,
    )


def _areas(trace: list[dict[str, Any]], track: list[dict[str, Any]], frame: LocalFrame, spec: MissionSpec,
           zones: list[KnownZone]) -> tuple[dict[str, float], list[str]]:
    """Each area's coverage (camera: photos' footprints over its surveyable part; no camera: the
    pattern's turning points the track passed), and the failures: short of AREA_COVERED, a leg's
    end not flown, a photo inside a zone."""
    if not spec.areas:
        return {}, []
    world = world_of(_with_zones(spec, zones))
    photos = [e for e in trace if e["ev"] == "photo"]
    footprints = [e["footprint"] for e in photos if "footprint" in e]
    flown = np.array([frame.to_local(e["lat"], e["lon"]) for e in track if e.get("alt", 0.0) > 1.0]) \
        if track else np.zeros((0, 2))
    coverage: dict[str, float] = {}
    reasons: list[str] = []
    for area in spec.areas:
        who = f"{area_kind(area)} {area.id}"
        try:
            planned = plan_area(area, world, altitude_m=spec.cruise_altitude_m)
        except CoverageFailure:
            continue  # nothing of it coverable in the final world: the plan said so, nothing to judge
        if planned.trigger_m > 0:
            share = covered_fraction(footprints, surveyable(planned, world))
            coverage[area.id] = share
            if share < AREA_COVERED:
                reasons.append(f"{who} covered {share:.1%} of its surveyable area (< {AREA_COVERED:.0%})")
            continue
        ends = [p.b for p in planned.passes] + [planned.entry]
        seen = [bool(len(flown)) and float(np.hypot(*(flown - e).T).min()) <= WAYPOINT_RADIUS_M for e in ends]
        coverage[area.id] = sum(seen) / len(seen)
        if not all(seen):
            reasons.append(f"{who}: {len(seen) - sum(seen)} of {len(seen)} turning points not flown")
    inside = [e for e in photos for z in zones if shapely.Polygon(z.polygon).contains(shapely.Point(
        frame.to_local(e["lat"], e["lon"]))) and e["t"] >= z.since_t]
    if inside:
        reasons.append(f"{len(inside)} photos taken inside a no-fly zone")
    return coverage, reasons


def _with_zones(spec: MissionSpec, zones: list[KnownZone]) -> MissionSpec:
    known = {z.id for z in spec.no_fly_zones}
    added = tuple(NoFlyZone(z.id, z.polygon) for z in zones if z.id not in known)
    return dataclasses.replace(spec, no_fly_zones=(*spec.no_fly_zones, *added))


def _serviced(
    trace: list[dict[str, Any]], frame: LocalFrame, targets: list[tuple[str, tuple[float, float], str]]
) -> dict[str, float]:
    """First time each target's own task action happened within 5 m of it (ROI: the vehicle within 5 m
    of the target when the ROI was set on the target)."""
    out: dict[str, float] = {}
    here: tuple[float, float] | None = None
    for e in trace:
        if "lat" in e:
            here = frame.to_local(e["lat"], e["lon"])
        kind = e["ev"]
        if kind not in SERVICE_EVENTS.values() or (kind == "video" and e.get("state") != "start"):
            continue
        for tid, at, task in targets:
            if tid in out or SERVICE_EVENTS[task] != kind:
                continue
            if kind == "roi":
                roi = e.get("roi")
                if not roi or here is None or math.dist(frame.to_local(roi[0], roi[1]), at) > 1.0:
                    continue
                where = here
            else:
                where = frame.to_local(e["lat"], e["lon"])
            if math.dist(where, at) <= SERVICE_RADIUS_M:
                out[tid] = float(e["t"])
    return out


def _visited(track: list[dict[str, Any]], frame: LocalFrame,
             targets: list[tuple[str, tuple[float, float], str]]) -> dict[str, float]:
    """For a trace with no camera or servo in it (a real SITL's ground-station record): first time
    the airborne track came within 5 m of each target. (Measured on PX4 SITL: a photo stop's hold
    still drifts at ~1 m/s, and a drop without a hold passes at 2-4 m/s, 0.1-0.7 m from the point.)"""
    out: dict[str, float] = {}
    for e in track:
        if e.get("alt", 0.0) <= 1.0:
            continue
        here = frame.to_local(e["lat"], e["lon"])
        for tid, at, _ in targets:
            if tid not in out and math.dist(here, at) <= SERVICE_RADIUS_M:
                out[tid] = float(e["t"])
    return out


def _inside(xy: np.ndarray, t: np.ndarray, shapes: list[tuple[str, Any, float]], grow_m: float) -> dict[str, int]:
    out: dict[str, int] = {}
    if not len(xy):
        return out
    points = shapely.points(xy)
    for sid, polygon, since in shapes:
        area = shapely.Polygon(polygon).buffer(grow_m)
        hits = int((shapely.contains(area, points) & (t >= since)).sum())
        if hits:
            out[sid] = hits
    return out


def _closest(xy: np.ndarray, polygons: list[Any]) -> float | None:
    if not len(xy) or not polygons:
        return None
    points = shapely.points(xy)
    return float(min(shapely.distance(shapely.Polygon(p), points).min() for p in polygons))


def _energy_wh(track: list[dict[str, Any]]) -> float | None:
    """Energy drawn from the battery: its charge at the first track sample less that at the last
    (the simulator's battery model integrated over every physics step; None for older traces)."""
    charge = [e["battery_wh"] for e in track if "battery_wh" in e]
    return float(charge[0] - charge[-1]) if len(charge) > 1 else None


def _commands(trace: list[dict[str, Any]], flavour: str) -> int | None:
    """Mission items of the first mission the vehicle accepted (ArduPilot's home placeholder not counted)."""
    for e in trace:
        if e["ev"] == "upload" and e.get("mission_type") == 0 and e.get("accepted"):
            dialect = DIALECTS.get(flavour)
            return int(e["count"]) - (dialect.offset if dialect else 0)  # ArduPilot's home placeholder
    return None


def event_success(event: dict[str, Any], sent_t: float | None, verdict: Verdict, solvable: bool) -> tuple[bool, str]:
    """Was the event carried out, judged from the trace: a new target serviced; a zone never entered
    and the mission completed; a raised target serviced before every other target still ahead."""
    kind = event["type"]
    if sent_t is None:
        return False, "never sent (the flight ended first)"
    if kind == "add_target":
        tid = event["target"]["id"]
        return (tid in verdict.serviced, "" if tid in verdict.serviced else f"new target {tid} not serviced")
    if kind == "add_no_fly_zone":
        zid = event["zone"]["id"]
        if zid in verdict.incursions:
            return False, f"zone {zid} entered"
        if not solvable:
            return False, f"unsolvable: zone {zid} covers a waypoint; no safe plan (zone kept clear)"
        return (verdict.completed, "" if verdict.completed else f"mission not completed after zone {zid}")
    if kind == "set_priority":
        ((tid, _),) = event["priorities"].items()
        if tid not in verdict.serviced:
            return False, f"raised target {tid} not serviced"
        later = {o: t for o, t in verdict.serviced.items() if o != tid and t > sent_t}
        first = verdict.serviced[tid]
        beaten = sorted(o for o, t in later.items() if t < first)
        return (not beaten, "" if not beaten else f"{', '.join(beaten)} serviced before raised target {tid}")
    return False, f"unknown event type {kind}"
