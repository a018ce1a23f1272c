"""Areas on the real SITLs (PX4 SIH, ArduCopter), through the real agent process at speed-up 5: a
survey with two holes (the camera triggering by distance along each pass, DO_SET_CAM_TRIGG_DIST
items the autopilot takes) and an expanding-square search, one tour, home. Ground truth is the
SITL's own position on its ground-station link: every pass flown end to end (its start and end
passed within 5 m, in order), the search's turning points passed, the agent counting every pass
and both areas done, one take-off, landed at home. A SITL has no camera: the photos' coverage is
the built-in simulator's part (tests/e2e/test_area_flights.py)."""

from __future__ import annotations

import json

import pytest
from e2e.harness import flight, progress

from umca.agent.mission_io import load_domain
from umca.modules.mission_schema import parse_mission
from umca.modules.planning import plan_mission

from .conftest import HAS_ARDUPILOT, HAS_PX4, NEITHER
from .flights import CONFIG, assert_flown_home, timings

if not (HAS_ARDUPILOT or HAS_PX4):
    pytest.skip(NEITHER, allow_module_level=True)

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(400)]

SURVEY = {"id": "S1", "type": "survey", "polygon": [[40, 60], [160, 60], [160, 150], [40, 150]],
          "holes": [[[70, 90], [90, 90], [90, 110], [70, 110]], [[120, 115], [135, 115], [135, 130], [120, 130]]],
          "footprint": [40, 30], "spacing": 25, "altitude": 25, "angle": 90}
SEARCH = {"id": "R1", "type": "search", "datum": [-80, 100], "pattern": "expanding_square", "spacing": 30,
          "extent": 45, "altitude": 25}
MISSION = {"version": 1, "name": "sitl-areas", "origin": {"lat": 47.397742, "lon": 8.545594, "alt": 488.0},
           "home": [0, 0], "cruise_altitude": 25, "cruise_speed": 8, "safety_margin": 5, "finish": "return_home",
           "areas": [SURVEY, SEARCH]}


async def _fly_the_areas(flavour: str, sitl, gcs, tmp_path, flights) -> None:  # type: ignore[no-untyped-def]
    plan = plan_mission(parse_mission(MISSION), load_domain())
    async with flight(tmp_path, flavour, MISSION, registry=flights, vehicle=sitl, agent_config=CONFIG) as f:
        await f.wait_airborne(timeout=120)
        final = await f.wait_finished(timeout=330)
    print(f"\nSITL timings {json.dumps(timings(f, gcs))}")
    areas = progress(final)["areas"]
    assert areas["S1"]["state"] == areas["R1"]["state"] == "done", areas
    assert areas["S1"]["passes_done"] == areas["S1"]["passes"] == len(plan.areas["S1"].coverage.passes), areas
    since = 0.0
    for p in plan.areas["S1"].coverage.passes:  # each pass flown from its start to its end, in order
        start = gcs.first_within(p.a, 5.0, since=since)
        assert start is not None, f"pass start {p.a} never passed within 5 m (after t={since:.1f})"
        end = gcs.first_within(p.b, 5.0, since=start.t)
        assert end is not None, f"pass end {p.b} never passed within 5 m after its start"
        since = end.t
    for p in plan.areas["R1"].coverage.passes:
        assert gcs.closest(p.b) <= 5.0, f"search turning point {p.b}: closest {gcs.closest(p.b):.1f} m"
    assert_flown_home(f, gcs, [])


@pytest.mark.skipif(not HAS_PX4, reason="PX4 SITL: set PX4_AUTOPILOT_DIR")
async def test_a_survey_with_two_holes_and_a_search_on_px4(px4_sitl, px4_gcs, tmp_path, flights) -> None:
    await _fly_the_areas("px4", px4_sitl, px4_gcs, tmp_path, flights)


@pytest.mark.skipif(not HAS_ARDUPILOT, reason="ArduPilot SITL: set ARDUPILOT_DIR or ARDUPILOT_BIN")
async def test_a_survey_with_two_holes_and_a_search_on_ardupilot(ardupilot_sitl, ardupilot_gcs, tmp_path,
                                                                  flights) -> None:
    await _fly_the_areas("ardupilot", ardupilot_sitl, ardupilot_gcs, tmp_path, flights)
