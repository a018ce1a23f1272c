"""Coverage planning (issue 23): survey sweeps, IAMSAR search patterns and corridors, around keep-outs."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import shapely
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from umca.modules.coverage import CoverageFailure, plan_area, remaining, search_legs
from umca.modules.mission import Camera, CorridorArea, SearchArea, SurveyArea
from umca.modules.path_planning import Keepout, build_free_space

MARGIN = 5.0


def rect(x0: float, y0: float, x1: float, y1: float) -> tuple[tuple[float, float], ...]:
    return ((x0, y0), (x1, y0), (x1, y1), (x0, y1))


def zone(kid: str, polygon) -> Keepout:  # type: ignore[no-untyped-def]
    return Keepout(kid, "no-fly zone", tuple((float(x), float(y)) for x, y in polygon))


def assert_flyable(coverage, polygon: shapely.Geometry | None, keepouts, clearance: float) -> None:  # type: ignore[no-untyped-def]
    """Every pass inside the area (when it has one) and every pass and way outside every margin."""
    shapes = [shapely.Polygon(k.polygon) for k in keepouts]
    for p in coverage.passes:
        line = shapely.LineString([p.a, p.b])
        if polygon is not None:
            assert polygon.buffer(1e-6).contains(line), p
        for s in shapes:
            assert line.distance(s) >= clearance - 1e-6, (p, s)
    for way in coverage.ways:
        line = shapely.LineString(way)
        for s in shapes:
            assert line.distance(s) >= clearance - 1e-6, (way, s)


def test_a_plain_rectangle_is_swept_along_its_long_side() -> None:
    area = SurveyArea(id="S1", polygon=rect(0, 0, 300, 100), footprint_m=(40.0, 30.0), side_overlap=0.5,
                      front_overlap=0.6)
    coverage = plan_area(area, build_free_space([], MARGIN), altitude_m=50)
    assert coverage.spacing_m == pytest.approx(20.0) and coverage.trigger_m == pytest.approx(12.0)
    assert len(coverage.passes) == 5 and coverage.turns == 4  # 100 m / 20 m, along the 300 m sides
    assert coverage.angle_deg in (90.0, 270.0)
    assert all(p.length_m == pytest.approx(300.0) for p in coverage.passes)
    polygon = shapely.Polygon(area.polygon)
    assert polygon.difference(coverage.footprints()).area == pytest.approx(0.0, abs=1e-6)
    assert coverage.lost == {}


def test_the_camera_sets_altitude_spacing_and_trigger_distance() -> None:
    """A 1-inch 20 MP camera (13.2 x 8.8 mm, 8.8 mm lens, 5472 x 3648 px) at 2 cm/px: 73 m up, a
    109 x 73 m footprint; 70 % side and 80 % front overlap give lines 32.8 m apart, a photo every 14.6 m."""
    camera = Camera(13.2, 8.8, 8.8, 5472, 3648)
    area = SurveyArea(id="S1", polygon=rect(0, 0, 400, 400), camera=camera, gsd_cm=2.0)
    assert area.flight_altitude(30.0) == pytest.approx(72.96, rel=1e-3)
    coverage = plan_area(area, build_free_space([], MARGIN), altitude_m=30)
    assert coverage.altitude_m == pytest.approx(72.96, rel=1e-3)
    assert coverage.footprint_m == pytest.approx((109.44, 72.96), rel=1e-3)
    assert coverage.spacing_m == pytest.approx(32.83, rel=1e-3) and coverage.trigger_m == pytest.approx(14.59, rel=1e-3)


def test_holes_and_a_zone_split_the_area_into_cells_and_the_zone_is_named() -> None:
    keepouts = [zone("Z2", rect(80, 40, 110, 70))]
    space = build_free_space(keepouts, MARGIN)
    area = SurveyArea(id="S1", polygon=rect(0, 0, 200, 120), holes=(rect(20, 20, 40, 40), rect(150, 80, 170, 100)),
                      footprint_m=(40.0, 30.0), side_overlap=0.5, front_overlap=0.6)
    coverage = plan_area(area, space, altitude_m=50)
    polygon = shapely.Polygon(area.polygon, [area.holes[0], area.holes[1]])
    assert_flyable(coverage, polygon, keepouts, space.clearance_m)
    assert len({p.cell for p in coverage.passes}) > 1
    assert set(coverage.lost) == {"Z2"}
    margin = shapely.Polygon(keepouts[0].polygon).buffer(space.clearance_m, quad_segs=32)
    assert coverage.lost["Z2"] == pytest.approx(margin.area, rel=0.01)
    # Nothing left out but the zone's margin.
    assert polygon.difference(coverage.footprints()).difference(margin.buffer(0.01)).area < 1e-6


def test_an_area_wholly_inside_a_zones_margin_is_a_named_failure() -> None:
    space = build_free_space([zone("Z9", rect(-10, -10, 60, 60))], MARGIN)
    area = SurveyArea(id="S1", polygon=rect(0, 0, 50, 50), footprint_m=(20.0, 20.0))
    with pytest.raises(CoverageFailure, match=r"S1.*Z9"):
        plan_area(area, space, altitude_m=50)


@st.composite
def surveys(draw):  # type: ignore[no-untyped-def]
    """A random polygon area (star-shaped about its centre), up to two holes, up to three zones."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    sides = int(rng.integers(4, 10))
    angles = np.sort(rng.uniform(0, 2 * np.pi, sides))
    radii = rng.uniform(60, 160, sides)
    shell = np.column_stack([200 + radii * np.cos(angles), 200 + radii * np.sin(angles)])
    polygon = shapely.Polygon(shell)
    assume(polygon.is_valid)  # a gap of more than 180 degrees between two angles can fold it
    holes = []
    for _ in range(draw(st.integers(0, 2))):
        c = rng.uniform(120, 280, 2)
        hole = shapely.box(c[0] - 10, c[1] - 10, c[0] + 10, c[1] + 10)
        if polygon.buffer(-2).contains(hole) and all(not hole.buffer(2).intersects(h) for h in holes):
            holes.append(hole)
    keepouts = []
    for k in range(draw(st.integers(0, 3))):
        c = rng.uniform(80, 320, 2)
        half = rng.uniform(5, 25)
        box = shapely.box(c[0] - half, c[1] - half, c[0] + half, c[1] + half)
        keepouts.append(zone(f"Z{k}", list(box.exterior.coords)[:-1]))
    across = float(rng.uniform(20, 60))
    angle = draw(st.sampled_from([None, 0.0, 33.0, 90.0]))
    area = SurveyArea(id="S1", polygon=tuple(map(tuple, shell.tolist())),
                      holes=tuple(tuple(map(tuple, list(h.exterior.coords)[:-1])) for h in holes),
                      footprint_m=(across, across * 0.75), side_overlap=float(rng.uniform(0.5, 0.8)),
                      front_overlap=0.7, angle_deg=angle)
    return area, keepouts


@settings(max_examples=60, deadline=None)
@given(surveys())
def test_every_sweep_line_is_inside_the_area_and_outside_every_margin(case) -> None:  # type: ignore[no-untyped-def]
    """And nothing is lost but what lies within a keep-out's margin; every cell's lines once."""
    area, keepouts = case
    space = build_free_space(keepouts, MARGIN)
    polygon = shapely.Polygon(area.polygon, [list(h) for h in area.holes])
    try:
        coverage = plan_area(area, space, altitude_m=50)
    except CoverageFailure:
        margins = shapely.union_all([shapely.Polygon(k.polygon).buffer(space.clearance_m * 1.01) for k in keepouts])
        assert polygon.difference(margins).area < polygon.area * 0.05
        return
    assert_flyable(coverage, polygon, keepouts, space.clearance_m)
    lines = [(p.cell, p.line, p.a) for p in coverage.passes]
    assert len(set(lines)) == len(lines)
    margins = shapely.union_all([shapely.Polygon(k.polygon).buffer(space.clearance_m * 1.01) for k in keepouts]) \
        if keepouts else shapely.Polygon()
    # What is not covered lies within reach of a margin or of the area's own outline: a sliver
    # narrower than a line spacing where the outline or a margin turns.
    reach = coverage.spacing_m
    uncovered = polygon.difference(coverage.footprints())
    near = shapely.union_all([margins.buffer(reach), polygon.exterior.buffer(reach),
                              *[shapely.LinearRing(h).buffer(reach) for h in area.holes]])
    assert uncovered.difference(near).area < 1e-3 * polygon.area
    lost_total = sum(coverage.lost.values())
    assert lost_total == pytest.approx(polygon.intersection(margins).area, rel=0.02, abs=1.0)


def test_expanding_square_legs_grow_by_the_track_spacing() -> None:
    area = SearchArea("X1", (0.0, 0.0), "expanding_square", spacing_m=10.0, extent_m=20.0)
    points = search_legs(area)
    legs = [math.dist(a, b) for a, b in itertools.pairwise(points)]
    assert legs[:6] == pytest.approx([10, 10, 20, 20, 30, 30])
    assert points[1] == pytest.approx((0.0, 10.0))  # bearing 0: north first
    assert points[2] == pytest.approx((10.0, 10.0))  # then right (east)
    assert max(abs(c) for p in points for c in p) >= 20.0


def test_sector_search_is_three_triangles_through_the_datum() -> None:
    area = SearchArea("X2", (100.0, 100.0), "sector", spacing_m=10.0, extent_m=50.0, bearing_deg=0.0)
    points = search_legs(area)
    assert len(points) == 10
    assert sum(p == pytest.approx((100.0, 100.0)) for p in points) == 4  # start, twice through, end
    spokes = sorted(round(math.degrees(math.atan2(p[0] - 100, p[1] - 100)) % 360) for p in points
                    if p != pytest.approx((100.0, 100.0)))
    assert spokes == [0, 60, 120, 180, 240, 300]
    assert all(math.dist(p, (100, 100)) == pytest.approx(50.0) for p in points if p != pytest.approx((100.0, 100.0)))


def test_a_search_leg_across_a_zone_is_cut_and_the_gap_flown_round() -> None:
    keepouts = [zone("Z1", rect(-5, 25, 5, 35))]
    space = build_free_space(keepouts, MARGIN)
    area = SearchArea("X1", (0.0, 0.0), "expanding_square", spacing_m=15.0, extent_m=40.0)
    coverage = plan_area(area, space, altitude_m=40)
    assert_flyable(coverage, None, keepouts, space.clearance_m)
    assert "Z1" in coverage.lost
    assert any(len(w) > 2 for w in coverage.ways)  # round the zone


def test_parallel_track_search_covers_the_square_about_the_datum() -> None:
    area = SearchArea("X3", (50.0, 50.0), "parallel", spacing_m=20.0, extent_m=60.0, bearing_deg=30.0)
    coverage = plan_area(area, build_free_space([], MARGIN), altitude_m=40)
    assert coverage.angle_deg == 30.0 and len(coverage.passes) == 6
    assert coverage.area_m2 == pytest.approx(120.0 * 120.0)


def test_a_corridor_is_flown_back_and_forth_across_its_width() -> None:
    keepouts = [zone("Z1", rect(140, -10, 160, 10))]
    space = build_free_space(keepouts, MARGIN)
    area = CorridorArea(id="C1", line=((0.0, 0.0), (300.0, 0.0), (300.0, 200.0)), width_m=60.0, spacing_m=20.0,
                        footprint_m=(25.0, 20.0))
    coverage = plan_area(area, space, altitude_m=40)
    assert_flyable(coverage, None, keepouts, space.clearance_m)
    ranks = [p.line for p in coverage.passes]
    assert sorted(set(ranks)) == [0, 1, 2]
    assert ranks == sorted(ranks)  # one line after the other, each once
    assert "Z1" in coverage.lost


@settings(max_examples=40, deadline=None)
@given(surveys(), st.floats(0.0, 1.0), st.integers(0, 2**32 - 1))
def test_a_zone_announced_mid_survey_never_refies_a_done_line(case, progress: float, seed: int) -> None:  # type: ignore[no-untyped-def]
    """The rest of the survey after a new zone: the lines flown are not flown again, the rest keep
    their order and are cut by the zone's margin, and the loss is the zone's share of what was not
    photographed yet."""
    area, keepouts = case
    try:
        coverage = plan_area(area, build_free_space(keepouts, MARGIN), altitude_m=50)
    except CoverageFailure:
        return
    done = int(progress * len(coverage.passes))
    rng = np.random.default_rng(seed)
    c, half = rng.uniform(100, 300, 2), float(rng.uniform(10, 40))
    new_zone = zone("NEW", list(shapely.box(c[0] - half, c[1] - half, c[0] + half, c[1] + half).exterior.coords)[:-1])
    space = build_free_space([*keepouts, new_zone], MARGIN)
    left = remaining(coverage, done, space)
    flown = shapely.union_all([shapely.LineString([p.a, p.b]) for p in coverage.passes[:done]])
    if left.coverage is not None:
        polygon = shapely.Polygon(area.polygon, [list(h) for h in area.holes])
        assert_flyable(left.coverage, polygon, [*keepouts, new_zone], space.clearance_m)
        rest = shapely.union_all([shapely.LineString([p.a, p.b]) for p in coverage.passes[done:]])
        for p in left.coverage.passes:  # a piece of a line still to fly, none of one flown
            line = shapely.LineString([p.a, p.b])
            assert rest.buffer(1e-6).contains(line)
            assert line.intersection(flown).length < 1e-6
        # in the order planned
        order = [next(k for k, q in enumerate(coverage.passes[done:]) if (q.cell, q.line) == (p.cell, p.line)
                      and shapely.LineString([q.a, q.b]).buffer(1e-6).contains(shapely.LineString([p.a, p.b])))
                 for p in left.coverage.passes]
        assert order == sorted(order)
    else:
        assert done == len(coverage.passes) or all(
            shapely.LineString([p.a, p.b]).distance(shapely.Polygon(new_zone.polygon)) < space.clearance_m + 1e-6
            for p in coverage.passes[done:])
    margin = shapely.Polygon(new_zone.polygon).buffer(space.clearance_m * 1.01)
    seen = coverage.footprints() if done == len(coverage.passes) else None
    assert left.newly_lost_m2 <= shapely.Polygon(area.polygon).intersection(margin).area + 1e-6
    if seen is not None:  # all flown: nothing new to lose
        assert left.newly_lost_m2 < 1.0


def _walls(x0: float, y0: float, x1: float, y1: float) -> list[Keepout]:
    """Four thin obstacles that wall in the box (x0, y0)-(x1, y1)."""
    return [Keepout("W", "obstacle", rect(x0, y0, x0 + 4, y1)), Keepout("E", "obstacle", rect(x1 - 4, y0, x1, y1)),
            Keepout("S", "obstacle", rect(x0, y0, x1, y0 + 4)), Keepout("N", "obstacle", rect(x0, y1 - 4, x1, y1))]


def _ways_clear(coverage, space) -> bool:  # type: ignore[no-untyped-def]
    segments = np.array([leg for way in coverage.ways for leg in itertools.pairwise(way)], dtype=float)
    return not len(segments) or not space.blocked(segments.reshape(-1, 2, 2)).any()


@pytest.mark.parametrize("holes", [(), tuple(rect(10 + 15 * i, 40, 14 + 15 * i, 60) for i in range(3))
                                   + tuple(rect(150 + 15 * i, 40, 154 + 15 * i, 60) for i in range(3))])
def test_lines_walled_in_by_keepouts_are_left_out_and_said(holes) -> None:  # type: ignore[no-untyped-def]
    """Found in review: cells no way reaches were dropped silently (up to 7 cells: every cell but
    one) or raised a bare ValueError (more than 7). Now the rest is flown and the walled-in part is
    named in ``lost``; every way between passes is clear."""
    keepouts = _walls(60, 20, 140, 80)
    space = build_free_space(keepouts, 3.0)
    area = SurveyArea(id="S1", polygon=rect(0, 0, 200, 100), holes=holes, spacing_m=10.0 if not holes else 3.0,
                      angle_deg=0.0)
    coverage = plan_area(area, space, altitude_m=50)
    inside = shapely.box(64, 24, 136, 76)
    assert not any(inside.intersects(shapely.LineString([p.a, p.b])) for p in coverage.passes)
    outside = [p for p in coverage.passes if not inside.buffer(3.5).intersects(shapely.LineString([p.a, p.b]))]
    assert len(outside) == len(coverage.passes) and coverage.pass_m > 1000
    assert coverage.lost["shut in by keep-outs"] > 0
    assert _ways_clear(coverage, space)


def test_a_search_from_inside_walls_never_crosses_them() -> None:
    """Found in review: a way with no route round the keep-outs was kept straight, through them."""
    space = build_free_space(_walls(60, 20, 140, 80), 3.0)
    area = SearchArea("X1", (100.0, 50.0), "expanding_square", spacing_m=10.0, extent_m=60.0)
    coverage = plan_area(area, space, altitude_m=40)
    assert _ways_clear(coverage, space) and coverage.lost["shut in by keep-outs"] > 0


def test_a_corridor_with_a_jog_shorter_than_its_width() -> None:
    """Found in review: the offset of a tight jog is two lines (a MultiLineString) and raised."""
    area = CorridorArea(id="C1", line=((0.0, 0.0), (10.0, 0.0), (10.0, 1.0), (20.0, 1.0), (20.0, 0.0), (30.0, 0.0)),
                        width_m=40.0, spacing_m=4.0)
    coverage = plan_area(area, build_free_space([], MARGIN), altitude_m=40)
    assert len({p.line for p in coverage.passes}) == 10


def test_two_new_zones_over_the_same_ground_lose_it_once() -> None:
    """Found in review: each new zone's share was counted in full, overlaps twice."""
    area = SurveyArea(id="S1", polygon=rect(0, 0, 100, 100), spacing_m=10.0, angle_deg=0.0, footprint_m=(10.0, 10.0))
    coverage = plan_area(area, build_free_space([], 3.0), altitude_m=50)
    one = remaining(coverage, 2, build_free_space([zone("Z1", rect(40, 40, 60, 60))], 3.0))
    two = remaining(coverage, 2, build_free_space([zone("Z1", rect(40, 40, 60, 60)), zone("Z2", rect(40, 40, 60, 60))],
                                                  3.0))
    assert two.newly_lost_m2 == pytest.approx(one.newly_lost_m2, rel=1e-6)
    assert sum(two.lost_by.values()) == pytest.approx(one.newly_lost_m2, rel=1e-6)


def test_no_line_spacing_is_a_named_failure() -> None:
    area = SurveyArea(id="S1", polygon=rect(0, 0, 100, 100), footprint_m=(20.0, 20.0), side_overlap=1.0)
    with pytest.raises(CoverageFailure, match="S1"):
        plan_area(area, build_free_space([], MARGIN), altitude_m=50)
    search = SearchArea("X1", (0.0, 0.0), "expanding_square", spacing_m=0.0, extent_m=60.0)
    with pytest.raises(CoverageFailure, match="X1"):
        plan_area(search, build_free_space([], MARGIN), altitude_m=50)


def test_a_zone_announced_round_the_rest_of_some_lines_leaves_them_out() -> None:
    area = SurveyArea(id="S1", polygon=rect(0, 0, 200, 100), spacing_m=10.0, angle_deg=0.0, footprint_m=(10.0, 10.0))
    coverage = plan_area(area, build_free_space([], 3.0), altitude_m=50)
    space = build_free_space(_walls(60, 20, 140, 80), 3.0)
    left = remaining(coverage, 1, space)
    assert left.coverage is not None and _ways_clear(left.coverage, space)
    assert left.coverage.lost["shut in by keep-outs"] > 0
    inside = shapely.box(64, 24, 136, 76)
    assert not any(inside.intersects(shapely.LineString([p.a, p.b])) for p in left.coverage.passes)
