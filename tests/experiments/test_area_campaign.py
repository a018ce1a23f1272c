"""The areas campaign: seeded and feasible by construction, and its judge counts what the photos saw."""

from __future__ import annotations

import dataclasses

import pytest

from umca.agent.mission_io import load_domain
from umca.experiments.areas import KINDS, build_area_campaign
from umca.experiments.judge import AREA_COVERED, judge
from umca.modules.coverage import plan_area
from umca.modules.geodesy import LocalFrame
from umca.modules.mission import MissionSpec
from umca.modules.planning import plan_mission
from umca.modules.routing import world_of

DOMAIN = load_domain()


def test_the_campaign_is_seeded_every_kind_planned_and_zones_come_mid_survey() -> None:
    cases = build_area_campaign(8, 1, DOMAIN)
    assert [c.category for c in cases] == [*KINDS, *KINDS]
    again = build_area_campaign(8, 1, DOMAIN)
    assert [c.spec for c in cases] == [c.spec for c in again] and [c.events for c in cases] == [c.events for c in again]
    assert [c.spec for c in build_area_campaign(8, 2, DOMAIN)] != [c.spec for c in cases]
    for case in cases:
        plan = plan_mission(case.spec, DOMAIN)
        (area,) = case.spec.areas
        assert plan.areas[area.id].coverage.passes
        if case.category == "survey-zone":
            (event,) = case.events
            assert event.type == "add_no_fly_zone" and event.t_s > 0


def _trace(spec: MissionSpec, photos: list[tuple[float, float]], footprint: tuple[float, float]) -> list[dict]:
    frame = LocalFrame(spec.origin)
    across, along = footprint
    out = [{"ev": "track", "t": 0.0, "lat": spec.origin.lat_deg, "lon": spec.origin.lon_deg, "alt": 0.0}]
    for k, (x, y) in enumerate(photos):
        lat, lon = frame.to_geodetic((x, y))
        corners = [[x - across / 2, y - along / 2], [x + across / 2, y - along / 2], [x + across / 2, y + along / 2],
                   [x - across / 2, y + along / 2]]
        out.append({"ev": "photo", "t": float(k), "lat": lat, "lon": lon, "alt": 40.0, "x": x, "y": y,
                    "footprint": corners})
    return out


def test_the_judge_counts_the_photos_footprints_over_the_surveyable_area() -> None:
    case = next(c for c in build_area_campaign(4, 1, DOMAIN) if c.category == "survey")
    spec = dataclasses.replace(case.spec, no_fly_zones=())
    coverage = plan_area(spec.areas[0], world_of(spec), altitude_m=30)
    across, along = coverage.footprint_m
    xs = [(p.a[0] + p.b[0]) / 2 for p in coverage.passes]
    centre = sum(xs) / len(xs)
    # a photo every trigger distance along every pass
    photos = [(p.a[0] + (p.b[0] - p.a[0]) * t / 20, p.a[1] + (p.b[1] - p.a[1]) * t / 20)
              for p in coverage.passes for t in range(21)]
    full = judge(_trace(spec, photos, (across, along)), spec, [], [], "px4")
    assert full.coverage["S1"] >= AREA_COVERED
    assert not any("covered" in r for r in (full.failure or "").split("; "))
    half = [p for p in photos if p[0] < centre]  # the photos of one side only
    partial = judge(_trace(spec, half, (across, along)), spec, [], [], "px4")
    assert 0.2 < partial.coverage["S1"] < 0.9
    assert f"survey S1 covered {partial.coverage['S1']:.1%}" in (partial.failure or "")
    none = judge(_trace(spec, [], (across, along)), spec, [], [], "px4")
    assert none.coverage["S1"] == pytest.approx(0.0)


@pytest.mark.e2e
@pytest.mark.timeout(300)
def test_a_survey_with_a_zone_mid_flight_is_flown_and_reported(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import json
    import subprocess
    import sys

    out = tmp_path / "areas"
    done = subprocess.run(
        [sys.executable, "-m", "umca.agent.cli", "experiment", "--campaign", "areas", "--runs", "4",
         "--missions", "survey-zone-0000", "--speedup", "20", "--out", str(out)],
        capture_output=True, text=True, timeout=280,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    (run,) = json.loads((out / "results.json").read_text())["runs"]
    assert run["completed"], run["failure"]
    assert run["coverage"]["S1"] >= AREA_COVERED and not run["zone_incursions"]
    (reply,) = run["replans"]
    assert reply["result"] == "replanned" and "% of the area lost to Z9" in reply["reason"]
    report = (out / "report.md").read_text()
    assert "coverage of the surveyable area" in report and "survey-zone-0000-ours-px4" in report
