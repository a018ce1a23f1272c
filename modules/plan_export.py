"""Plans as documents: the QGroundControl ``.plan`` file and the JSON plan report.

The ``.plan`` layout is QGroundControl's (``fileType: Plan``, mission version 2 with
``SimpleItem`` entries whose ``params`` are ``[p1, p2, p3, p4, lat, lon, alt]``, ``geoFence``
version 2 with exclusion polygons, ``rallyPoints``); MAVSDK's
``mission_raw.import_qgroundcontrol_mission`` reads it back.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from umca.modules.geodesy import LocalFrame
from umca.modules.mavlink_commands import (
    AUTOPILOT_PX4,
    COMMAND_NAMES,
    FRAME_GLOBAL_INT,
    FRAME_GLOBAL_RELATIVE_ALT_INT,
    TYPE_QUADROTOR,
)
from umca.modules.planning import AreaPlan, Plan
from umca.modules.trajectory import MissionItem

# QGroundControl writes the float frames in .plan files (it converts to *_INT on upload).
_QGC_FRAME = {FRAME_GLOBAL_RELATIVE_ALT_INT: 3, FRAME_GLOBAL_INT: 0}
REPORT_VERSION = 1


def _num(value: float) -> float | None:
    return None if math.isnan(value) else value


def _qgc_item(item: MissionItem, jump_id: int) -> dict[str, Any]:
    positional = item.frame in _QGC_FRAME
    lat = item.x / 1e7 if positional else 0
    lon = item.y / 1e7 if positional else 0
    alt = item.z if positional else 0
    out: dict[str, Any] = {
        "autoContinue": bool(item.autocontinue),
        "command": item.command,
        "doJumpId": jump_id,
        "frame": _QGC_FRAME.get(item.frame, item.frame),
        "params": [_num(item.param1), _num(item.param2), _num(item.param3), _num(item.param4), lat, lon, alt],
        "type": "SimpleItem",
    }
    if positional:
        out["Altitude"] = alt
        out["AltitudeMode"] = 1 if item.frame == FRAME_GLOBAL_RELATIVE_ALT_INT else 2
        out["AMSLAltAboveTerrain"] = None
    return out


def qgc_plan(plan: Plan, *, firmware_type: int = AUTOPILOT_PX4) -> dict[str, Any]:
    spec = plan.spec
    frame = LocalFrame(spec.origin)
    home_lat, home_lon = frame.to_geodetic(spec.home)
    polygons = []
    for zone in spec.no_fly_zones:
        geo = frame.to_geodetic_many(zone.polygon)
        polygons.append({"inclusion": False, "polygon": [[float(a), float(b)] for a, b in geo], "version": 1})
    return {
        "fileType": "Plan",
        "groundStation": "UMCA",
        "version": 1,
        "mission": {
            "version": 2,
            "firmwareType": firmware_type,
            "vehicleType": TYPE_QUADROTOR,
            "cruiseSpeed": spec.cruise_speed_m_s,
            "hoverSpeed": spec.cruise_speed_m_s,
            "globalPlanAltitudeMode": 1,
            "plannedHomePosition": [home_lat, home_lon, spec.origin.alt_m],
            "items": [_qgc_item(item, k + 1) for k, item in enumerate(plan.flight.items)],
        },
        "geoFence": {"version": 2, "polygons": polygons, "circles": []},
        "rallyPoints": {"version": 2, "points": []},
    }


def _area_report(p: AreaPlan) -> dict[str, Any]:
    c = p.coverage
    return {"kind": c.kind, "passes": [[_xy(q.a), _xy(q.b)] for q in c.passes], "pass_ids": list(p.pass_ids),
            "spacing_m": round(c.spacing_m, 3), "trigger_m": round(c.trigger_m, 3),
            "altitude_m": c.altitude_m, "angle_deg": round(c.angle_deg, 2), "length_m": round(c.length_m, 2),
            "turns": c.turns, "area_m2": round(c.area_m2, 1), "lost": p.losses(),
            "newly_lost_m2": round(p.newly_lost_m2, 1)}


def _xy(p: tuple[float, float]) -> list[float]:
    return [round(p[0], 3), round(p[1], 3)]


def plan_report(plan: Plan, timings_ms: Mapping[str, float] | None = None) -> dict[str, Any]:
    """Everything about a plan, for people and tools: tree, tasks, route, items, figures."""
    spec = plan.spec
    frame = LocalFrame(spec.origin)
    legs = []
    for leg in plan.route.legs:
        geo = frame.to_geodetic_many(leg.path)
        legs.append({
            "to": leg.to, "length_m": round(leg.length_m, 3),
            "path": [_xy(p) for p in leg.path],
            "path_geo": [[round(float(a), 8), round(float(b), 8)] for a, b in geo],
        })
    report: dict[str, Any] = {
        "version": REPORT_VERSION,
        "ok": True,
        "mission": spec.name,
        "summary": {
            "stops": len(plan.route.order),
            "order": list(plan.route.order),
            "distance_m": round(plan.flight.distance_m, 2),
            "flight_time_s": round(plan.flight.flight_time_s, 1),
            "items": len(plan.flight.items),
            "commands": plan.tasks.command_count,
            "fence_items": len(plan.flight.fence),
            "tree_nodes": plan.tree.size,
            "tree_levels": plan.tree.levels,
            "order_exact": plan.route.exact,
            "dropped": dict(plan.dropped),
        },
        "tree": plan.tree.to_dict(),
        "tasks": [
            {"task": t.task, "goal": t.goal, "subject": t.subject,
             "commands": [{"command": c.command, "name": c.name, "params": [_num(p) for p in c.params]}
                          for c in t.commands]}
            for t in plan.tasks.sequence
        ],
        "route": {"start": _xy(plan.route.start), "order": list(plan.route.order),
                  "length_m": round(plan.route.length_m, 3), "legs": legs,
                  "escape": None if plan.route.escape is None else
                  {"inside": list(plan.route.escape.inside), "to": _xy(plan.route.escape.to)},
                  "lead_in": None if plan.route.lead_in is None else _xy(plan.route.lead_in),
                  "lead_in_via": [_xy(p) for p in plan.route.lead_in_via]},
        "items": [dict(i.to_dict(), name=COMMAND_NAMES.get(i.command, str(i.command))) for i in plan.flight.items],
        "fence": [i.to_dict() for i in plan.flight.fence],
    }
    if plan.areas:
        report["areas"] = {a: _area_report(p) for a, p in plan.areas.items()}
    if timings_ms is not None:
        report["timings_ms"] = {k: round(v, 3) for k, v in timings_ms.items()}
    return report
