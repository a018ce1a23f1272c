"""The areas campaign (``umca experiment --campaign areas``): seeded surveys with holes, searches,
corridors, and surveys with a zone announced over their part not yet flown; and its report.

Pure up to the report (no I/O in the builders): the same run count and seed give the same missions
and events. Each mission is flown through the real agent like the paper's and judged from the
trace (:mod:`umca.experiments.judge`): the photos' ground footprints over each area's surveyable
part, the search patterns' turning points, the zones never entered, no photo inside one.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import statistics
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from umca.experiments.campaign import CLIMB_M_S, CampaignEvent, MissionCase
from umca.modules import contract
from umca.modules.domain import Domain
from umca.modules.mission import (
    Camera,
    CorridorArea,
    GeoPoint,
    MissionSpec,
    NoFlyZone,
    SearchArea,
    SurveyArea,
)
from umca.modules.planning import PlanningFailure, plan_mission

KINDS = ("survey", "search", "corridor", "survey-zone")
ORIGIN = GeoPoint(47.397742, 8.545594, 488.0)
# The simulator's camera (its default field of view, 73.7 x 53.1 degrees): a 1" sensor, 8.8 mm lens.
CAMERA = Camera(13.2, 8.8, 8.8, 5472, 3648)
PATTERNS = ("expanding_square", "sector", "parallel")
ZONE_AT_PASS = 0.45  # the zone is announced when about this share of the survey's passes are flown


def build_area_campaign(runs: int, seed: int, domain: Domain) -> list[MissionCase]:
    """``runs`` missions, the four kinds in turn, each feasible by construction."""
    cases = []
    for i in range(runs):
        kind = KINDS[i % len(KINDS)]
        rng = np.random.default_rng(np.random.SeedSequence([seed, 23, i]))
        case_id = f"{kind}-{i // len(KINDS):04d}"
        spec = _mission(kind, rng, case_id)
        events: tuple[CampaignEvent, ...] = ()
        if kind == "survey-zone":
            events = _zone_mid_survey(spec, domain, case_id)
        cases.append(MissionCase(case_id, kind, int(rng.integers(2**31)), spec, events,
                                 notes={"areas": [a.id for a in spec.areas]}))
    return cases


def _mission(kind: str, rng: np.random.Generator, name: str) -> MissionSpec:
    bearing = rng.uniform(0, 2 * math.pi)
    far = rng.uniform(180, 300)
    centre = (far * math.sin(bearing), far * math.cos(bearing))
    zones: tuple[NoFlyZone, ...] = ()
    if kind in ("survey", "survey-zone"):
        area, zones = _survey(rng, centre, with_zone=kind == "survey")
    elif kind == "search":
        area = SearchArea("R1", centre, PATTERNS[int(rng.integers(len(PATTERNS)))], float(rng.uniform(30, 45)),
                          float(rng.uniform(80, 130)), float(rng.uniform(0, 90)), 40.0)
    else:
        area = _corridor(rng, centre)
    return MissionSpec(origin=ORIGIN, name=name, cruise_altitude_m=30.0, cruise_speed_m_s=8.0, safety_margin_m=5.0,
                       no_fly_zones=zones, areas=(area,))


def _survey(rng: np.random.Generator, centre: tuple[float, float],
            with_zone: bool) -> tuple[SurveyArea, tuple[NoFlyZone, ...]]:
    """A rotated quadrilateral 160-260 m across with one or two square holes apart inside it; with
    ``with_zone``, one time in two a zone across one of its sides (what it takes is named)."""
    w, h = rng.uniform(80, 130, 2)
    angle = rng.uniform(0, math.pi / 2)
    jitter = rng.uniform(-0.12, 0.12, (4, 2)) * [w, h]
    corners = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) + jitter
    polygon = _placed(corners, angle, centre)
    shell = shapely.Polygon(polygon)
    holes: list[tuple[tuple[float, float], ...]] = []
    for _ in range(int(rng.integers(1, 3))):
        for _attempt in range(50):
            half = rng.uniform(10, 20)
            at = rng.uniform(-0.5, 0.5, 2) * [w, h]
            hole = _placed(np.array([[-half, -half], [half, -half], [half, half], [-half, half]]) + at, angle, centre)
            shape = shapely.Polygon(hole)
            if shell.buffer(-8).contains(shape) and all(shape.distance(shapely.Polygon(o)) > 8 for o in holes):
                holes.append(hole)
                break
    zones: tuple[NoFlyZone, ...] = ()
    if with_zone and rng.random() < 0.5:
        edge = corners[0] + (corners[1] - corners[0]) * rng.uniform(0.3, 0.7)
        half = rng.uniform(15, 25)
        zones = (NoFlyZone("Z1", _placed(np.array([[-half, -half], [half, -half], [half, half], [-half, half]]) + edge,
                                         angle, centre)),)
    area = SurveyArea(id="S1", polygon=polygon, holes=tuple(holes), camera=CAMERA,
                      altitude_m=float(rng.uniform(40, 55)), side_overlap=0.7, front_overlap=0.75)
    return area, zones


def _corridor(rng: np.random.Generator, centre: tuple[float, float]) -> CorridorArea:
    heading = rng.uniform(0, 2 * math.pi)
    points = [centre]
    for _ in range(2):
        heading += rng.uniform(-0.6, 0.6)
        step = rng.uniform(120, 200)
        x, y = points[-1]
        points.append((x + step * math.sin(heading), y + step * math.cos(heading)))
    return CorridorArea(id="C1", line=tuple((float(x), float(y)) for x, y in points),
                        width_m=float(rng.uniform(40, 70)), camera=CAMERA, altitude_m=45.0, side_overlap=0.6,
                        front_overlap=0.7)


def _placed(corners: np.ndarray, angle: float, centre: tuple[float, float]) -> tuple[tuple[float, float], ...]:
    rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    pts = corners @ rot.T + centre
    return tuple((float(x), float(y)) for x, y in pts)


def _zone_mid_survey(spec: MissionSpec, domain: Domain, case_id: str) -> tuple[CampaignEvent, ...]:
    """A zone over the middle of the survey's last passes (not flown yet when it comes), announced
    when about ZONE_AT_PASS of the passes are flown by the plan's estimated timeline."""
    try:
        plan = plan_mission(spec, domain)
    except PlanningFailure:
        return ()
    coverage = plan.areas["S1"].coverage
    to_entry = plan.route.legs[0].length_m
    passes = coverage.passes
    k = max(1, int(ZONE_AT_PASS * len(passes)))
    along = sum(p.length_m for p in passes[:k]) + sum(_polyline_m(w) for w in coverage.ways[:k])
    t_s = round(spec.cruise_altitude_m / CLIMB_M_S + (to_entry + along) / spec.cruise_speed_m_s + 2.0 * k, 1)
    last = passes[-1]
    mx, my = (last.a[0] + last.b[0]) / 2, (last.a[1] + last.b[1]) / 2
    zone = {"id": "Z9", "polygon": [[mx - 20, my - 25], [mx + 20, my - 25], [mx + 20, my + 25], [mx - 20, my + 25]]}
    payload = {"v": contract.PAYLOAD_VERSION, "id": f"{case_id}-e1-add_no_fly_zone", "type": "add_no_fly_zone",
               "zone": zone}
    return (CampaignEvent(t_s, payload, note=f"zone Z9 over the survey's last passes, after ~{k} of {len(passes)}"),)


def _polyline_m(points: tuple[tuple[float, float], ...]) -> float:
    return sum(math.dist(a, b) for a, b in itertools.pairwise(points))


# --- the report -------------------------------------------------------------------------------------


def summarise_areas(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Coverage by kind (median, worst), completion, zones entered, photos."""
    out: dict[str, Any] = {"runs": len(records), "completed": sum(bool(r["completed"]) for r in records),
                           "runs_with_incursions": sum(1 for r in records if r["zone_incursions"])}
    camera = [v for r in records for a, v in (r.get("coverage") or {}).items() if not a.startswith("R")]
    out["camera_coverage"] = _stats(camera)
    out["by_kind"] = {}
    for kind in KINDS:
        rs = [r for r in records if r["category"] == kind]
        values = [v for r in rs for v in (r.get("coverage") or {}).values()]
        out["by_kind"][kind] = {"runs": len(rs), "completed": sum(bool(r["completed"]) for r in rs),
                                "coverage": _stats(values)}
    out["failures"] = [{"id": r["id"], "failure": r["failure"]} for r in records if not r["completed"]]
    return out


def _stats(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"median": None, "worst": None, "n": 0}
    return {"median": statistics.median(values), "worst": min(values), "n": len(values)}


def render_area_markdown(meta: dict[str, Any], records: list[dict[str, Any]], s: dict[str, Any]) -> str:
    def pct(v: float | None) -> str:
        return "—" if v is None else f"{100 * v:.2f} %"

    lines = [
        f"# Areas campaign: {s['runs']} runs (seed {meta['seed']}, {', '.join(meta['flavours'])}, "
        f"{meta['speedup']:g}x)",
        "",
        "Surveys with holes, searches (IAMSAR patterns), corridors, and surveys with a zone announced over "
        "their part not yet flown; flown through the real agent and broker on the simulator, judged from "
        "its trace only: an area with a camera by the union of the photos' ground footprints over its "
        "surveyable part (the area, holes out, less every keep-out's margin, zones sent in flight "
        "included); a search without a camera by the turning points its track passed.",
        "",
        f"- completed: **{s['completed']} / {s['runs']}**; runs with a zone entered: {s['runs_with_incursions']}",
        f"- coverage of the surveyable area (camera areas, {s['camera_coverage']['n']}): median "
        f"**{pct(s['camera_coverage']['median'])}**, worst **{pct(s['camera_coverage']['worst'])}** "
        f"(goal ≥ 99.5 % median, ≥ 98 % worst)",
        "",
        "| kind | runs | completed | coverage median | worst |",
        "|---|---|---|---|---|",
    ]
    for kind, k in s["by_kind"].items():
        if k["runs"]:
            lines.append(f"| {kind} | {k['runs']} | {k['completed']} | {pct(k['coverage']['median'])} | "
                         f"{pct(k['coverage']['worst'])} |")
    lines += ["", "| run | completed | coverage | replies | failure |", "|---|---|---|---|---|"]
    for r in records:
        cov = ", ".join(f"{a} {100 * v:.2f} %" for a, v in (r.get("coverage") or {}).items())
        replies = "; ".join(f"{e['result']}: {e['reason']}" if e.get("reason") else str(e["result"])
                            for e in r["replans"])
        lines.append(f"| {r['id']} | {'yes' if r['completed'] else 'no'} | {cov} | {replies or '—'} | "
                     f"{r['failure'] or ''} |")
    flavour = "both" if len(meta["flavours"]) > 1 else meta["flavours"][0]
    lines += ["", f"Command: `umca experiment --campaign areas --runs {meta['runs_requested']} "
                  f"--seed {meta['seed']} --flavour {flavour} --speedup {meta['speedup']:g} --jobs {meta['jobs']} "
                  f"--out DIR`", ""]
    return "\n".join(lines)


def draw_area_maps(out: Path, records: list[dict[str, Any]]) -> list[str]:
    """A map of the first run of each kind (the area, its passes as planned in the final world,
    the flown track and every photo's ground footprint), if the ground side's pictures are here.
    Returns the file names drawn."""
    try:
        from umca.ground.render import render_map
    except ImportError:
        return []
    from umca.agent.mission_io import load_mission
    from umca.modules.coverage import CoverageFailure, plan_area
    from umca.modules.geodesy import LocalFrame
    from umca.modules.routing import world_of
    from umca.sitl_scripts.sim.trace import read_trace

    drawn = []
    for kind in KINDS:
        record = next((r for r in records if r["category"] == kind), None)
        if record is None or not (out / record["trace_file"]).exists():
            continue
        spec = load_mission(out / record["mission_file"])
        zones = [json.loads(line)["payload"]["zone"] for line in (out / record["events_file"]).read_text().splitlines()
                 if line.strip() and json.loads(line)["payload"]["type"] == "add_no_fly_zone"]
        spec = dataclasses.replace(spec, no_fly_zones=(*spec.no_fly_zones, *(
            NoFlyZone(z["id"], tuple(tuple(p) for p in z["polygon"])) for z in zones)))
        trace = read_trace(str(out / record["trace_file"]))
        frame = LocalFrame(spec.origin)
        track = [frame.to_local(e["lat"], e["lon"]) for e in trace if e["ev"] == "track" and e.get("alt", 0) > 1]
        world = world_of(spec)
        coverages = {}
        for area in spec.areas:
            try:
                coverages[area.id] = plan_area(area, world, altitude_m=spec.cruise_altitude_m)
            except CoverageFailure:
                continue
        name = f"{record['id']}.png"
        cov = ", ".join(f"{a} {100 * v:.2f} %" for a, v in (record.get("coverage") or {}).items())
        render_map(out / name, spec, None, track=track, coverages=coverages,
                   photos=[e["footprint"] for e in trace if e["ev"] == "photo" and "footprint" in e],
                   title=f"{record['id']}: covered {cov}")
        drawn.append(name)
    return drawn
