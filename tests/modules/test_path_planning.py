"""PPM geometry: shortest collision-free paths on the visibility graph of the inflated keep-outs."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import shapely
from chain_helpers import square
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from umca.modules.path_planning import Keepout, build_free_space, connect_stops, why_unreachable

MARGIN = 5.0


def keepout(kid: str, polygon, kind: str = "obstacle") -> Keepout:
    return Keepout(kid, kind, tuple(tuple(map(float, p)) for p in polygon))


def path_length(path) -> float:
    return sum(math.dist(a, b) for a, b in itertools.pairwise(path))


def clearance(path, polygons) -> float:
    line = shapely.LineString(path) if len(path) > 1 else shapely.Point(path[0])
    return min(line.distance(p) for p in polygons) if polygons else math.inf


def reference_length(keepouts, margin: float, a, b) -> float:
    """An independent shortest path: a fine round buffer's vertices, shapely visibility, Dijkstra."""
    if not keepouts:
        return math.dist(a, b)
    polys = shapely.polygons([shapely.linearrings(k.polygon) for k in keepouts])
    nodes = [a, b]
    for p in polys:
        nodes += list(p.buffer(margin * 1.002, quad_segs=12).exterior.coords)[:-1]
    pts = np.asarray(nodes, dtype=float)
    i, j = np.triu_indices(len(pts), k=1)
    lines = shapely.linestrings(np.stack([pts[i], pts[j]], axis=1))
    near = shapely.STRtree(polys).query(lines, predicate="dwithin", distance=margin * 0.999)[0]
    ok = np.ones(len(i), dtype=bool)
    ok[near] = False
    w = np.hypot(*(pts[i] - pts[j]).T)
    graph = csr_matrix((w[ok], (i[ok], j[ok])), shape=(len(pts), len(pts)))
    return float(dijkstra(graph, directed=False, indices=0)[1])


def test_free_space_is_a_straight_line() -> None:
    space = build_free_space((), MARGIN)
    graph = connect_stops(space, [(0, 0), (30, 40), (-10, 0)])
    assert graph.distance[0, 1] == pytest.approx(50.0)
    assert graph.path(0, 1) == [(0.0, 0.0), (30.0, 40.0)]
    assert graph.distance[1, 2] == pytest.approx(math.hypot(40, 40))


def test_around_one_square() -> None:
    ko = [keepout("O1", square(50, 0, 10))]
    space = build_free_space(ko, MARGIN)
    graph = connect_stops(space, [(0, 0), (100, 0)])
    path = graph.path(0, 1)
    assert len(path) > 2  # bends at the corners
    assert clearance(path, [shapely.Polygon(ko[0].polygon)]) >= MARGIN
    assert graph.distance[0, 1] == pytest.approx(path_length(path))
    exact = reference_length(ko, MARGIN, (0, 0), (100, 0))
    assert exact <= graph.distance[0, 1] <= exact * 1.01


@st.composite
def worlds(draw):
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    polys = []
    for k in range(draw(st.integers(1, 5))):
        c = rng.uniform(20, 180, 2)
        sides = int(rng.integers(3, 8))
        angles = np.sort(rng.uniform(0, 2 * np.pi, sides))
        radii = rng.uniform(5, 25, sides)
        polygon = shapely.Polygon(np.column_stack([c[0] + radii * np.cos(angles), c[1] + radii * np.sin(angles)]))
        if polygon.is_valid and polygon.area > 1:
            polys.append(keepout(f"K{k}", list(polygon.exterior.coords)[:-1], rng.choice(["obstacle", "no-fly zone"])))
    stops = [tuple(rng.uniform(0, 200, 2)) for _ in range(draw(st.integers(2, 5)))]
    return polys, stops


@settings(max_examples=100, deadline=None)
@given(worlds())
def test_paths_are_clear_and_shortest(world) -> None:
    keepouts, stops = world
    space = build_free_space(keepouts, MARGIN)
    graph = connect_stops(space, stops)
    polys = [shapely.Polygon(k.polygon) for k in keepouts]
    for i in range(len(stops)):
        for j in range(i + 1, len(stops)):
            d = graph.distance[i, j]
            if not math.isfinite(d):
                # a stop without clearance, or one really shut in: with 10% more clearance there is
                # no path either (the corners sit up to 8% further out than the round margin)
                if graph.clear[i] and graph.clear[j]:
                    assert math.isinf(reference_length(keepouts, space.clearance_m * 1.1, stops[i], stops[j]))
                continue
            path = graph.path(i, j)
            assert path[0] == pytest.approx(stops[i]) and path[-1] == pytest.approx(stops[j])
            assert clearance(path, polys) >= MARGIN
            assert d == pytest.approx(path_length(path), rel=1e-9)
            assert d >= math.dist(stops[i], stops[j]) - 1e-9
    # optimality against the independent reference, for the first pair
    if math.isfinite(graph.distance[0, 1]) and graph.clear[0] and graph.clear[1]:
        exact = reference_length(keepouts, space.clearance_m, stops[0], stops[1])
        if graph.distance[0, 1] > exact * 1.01 + 0.1:
            # A gap the round margin leaves open may be shut by the corners (up to 8% further out):
            # then the way round it, which a 10% larger round margin also takes, and no longer.
            assert graph.distance[0, 1] <= reference_length(keepouts, space.clearance_m * 1.1,
                                                            stops[0], stops[1]) + 1e-6


def test_stop_inside_or_near_a_keepout_is_explained() -> None:
    ko = [keepout("Z1", square(50, 50, 10), "no-fly zone"), keepout("O1", square(150, 50, 10))]
    space = build_free_space(ko, MARGIN)
    graph = connect_stops(space, [(0, 0), (50, 50), (150, 63), (100, 100)])
    assert not graph.clear[1] and not graph.clear[2] and graph.clear[3]
    assert why_unreachable(space, graph, 1) == "inside no-fly zone Z1"
    assert why_unreachable(space, graph, 2) == "within the 5 m safety margin of obstacle O1"
    assert math.isinf(graph.distance[0, 1]) and math.isfinite(graph.distance[0, 3])


def test_a_ring_of_zones_encloses_and_is_named() -> None:
    # four bars around (100, 100) with 4 m gaps: closed by the 5 m margin
    bars = [[[80, 80], [118, 80], [118, 84], [80, 84]], [[122, 80], [126, 80], [126, 118], [122, 118]],
            [[82, 122], [126, 122], [126, 126], [82, 126]], [[74, 88], [78, 88], [78, 126], [74, 126]]]
    ko = [keepout(f"Z{k + 1}", b, "no-fly zone") for k, b in enumerate(bars)] + [keepout("O9", square(300, 300, 5))]
    space = build_free_space(ko, MARGIN)
    graph = connect_stops(space, [(0, 0), (100, 100), (200, 0)])
    assert graph.clear[1] and math.isinf(graph.distance[0, 1]) and math.isfinite(graph.distance[0, 2])
    reason = why_unreachable(space, graph, 1)
    assert reason.startswith("enclosed by ")
    assert set(reason.removeprefix("enclosed by ").split(", ")) == {f"no-fly zone Z{k}" for k in range(1, 5)}


def test_a_wide_gap_lets_the_route_in() -> None:
    bars = [[[80, 80], [118, 80], [118, 84], [80, 84]], [[140, 80], [144, 80], [144, 118], [140, 118]]]
    space = build_free_space([keepout(f"Z{k}", b, "no-fly zone") for k, b in enumerate(bars)], MARGIN)
    graph = connect_stops(space, [(0, 0), (100, 100)])
    assert math.isfinite(graph.distance[0, 1])


def test_general_polygons_can_be_flown_around() -> None:
    """Regression: GEOS spans a small fillet with one long chord, which came inside the margin, so
    neighbouring corners of most non-rectangular polygons could not see each other and a stop
    beside such a polygon looked unreachable (here: no path at all around one hexagon)."""
    hexagon = [(123.28, 138.20), (103.03, 141.49), (111.58, 134.94),
               (108.83, 131.04), (104.70, 117.03), (127.81, 124.26)]
    space = build_free_space([keepout("K1", hexagon, "no-fly zone")], MARGIN)
    graph = connect_stops(space, [(112.88, 154.40), (168.56, 94.73)])
    assert math.isfinite(graph.distance[0, 1])
    assert graph.distance[0, 1] <= reference_length(space.keepouts, space.clearance_m,
                                                    (112.88, 154.40), (168.56, 94.73)) * 1.01
    i, _j, _ = space.corner_edges
    assert len(i) >= space.corner_count  # at least the hull's own sides


def test_corner_graph_is_built_once_per_world() -> None:
    space = build_free_space([keepout("O1", square(50, 0, 10)), keepout("O2", [[100, 40], [120, 40], [110, 60]])],
                             MARGIN)
    assert space.corner_count > 0
    first = connect_stops(space, [(0, 0), (100, 0)])
    second = connect_stops(space, [(0, 0), (100, 0), (110, 100)])
    assert second.distance[0, 1] == pytest.approx(first.distance[0, 1])
    assert space.clearance_m > MARGIN


def test_a_stop_inside_a_corner_polygon_but_clear_of_the_margin_is_reached_directly() -> None:
    """Hypothesis found it: a stop 5.29 m from a zone (margin 5 m) sits inside the polygon that
    circumscribes the round margin. Tangent-only stop edges left it a 144 m detour; the shortest
    clear path is 78 m (the straight line passes 4.7 m from the zone)."""
    zone = keepout("K1", ((57.662, 137.233), (45.121, 141.235), (35.982, 151.062), (36.122, 136.475),
                          (29.218269738071832, 118.84850995208505), (33.809, 112.732), (49.219, 123.893)),
                   "no-fly zone")
    a, b = (34.497005160410296, 44.16050174692128), (24.213313537218273, 120.54882844354644)
    space = build_free_space([zone], MARGIN)
    graph = connect_stops(space, [a, b])
    assert graph.clear.all()
    path = graph.path(0, 1)
    assert clearance(path, [shapely.Polygon(zone.polygon)]) >= MARGIN
    assert graph.distance[0, 1] <= reference_length([zone], space.clearance_m, a, b) * 1.01 + 0.1


@st.composite
def graphs(draw):  # type: ignore[no-untyped-def]
    """Random undirected graphs as the planner builds them: nodes, sources first, each edge once (a
    sparse matrix would add up a repeated one) with its length, zero too."""
    total = draw(st.integers(1, 30))
    s = draw(st.integers(1, total))
    pairs = draw(st.lists(st.tuples(st.integers(0, total - 1), st.integers(0, total - 1))
                          .filter(lambda e: e[0] < e[1]), max_size=80, unique=True))
    lengths = draw(st.lists(st.sampled_from([0.0, 1.0, 2.5]) | st.floats(0.0, 1e4), min_size=len(pairs),
                            max_size=len(pairs)))
    r = np.array([a for a, _ in pairs], dtype=int)
    q = np.array([b for _, b in pairs], dtype=int)
    return total, s, r, q, np.array(lengths, dtype=float)


def _walk(pred: np.ndarray, a: int, b: int, limit: int) -> list[int]:
    nodes = [b]
    while nodes[-1] != a:
        nodes.append(int(pred[a, nodes[-1]]))
        assert nodes[-1] >= 0 and len(nodes) <= limit, nodes  # no dead end, no cycle
    return nodes[::-1]


@settings(max_examples=300, deadline=None)
@given(graphs())
def test_the_edge_list_shortest_paths_are_scipys(graph) -> None:  # type: ignore[no-untyped-def]
    """Small graphs are solved without scipy (its loading is most of a command's start-up): the same
    distances as scipy's Dijkstra, and every predecessor chain a shortest path of that length."""
    from umca.modules.path_planning import _sparse_stop_paths, stop_paths

    total, s, r, q, w = graph
    dist, pred = stop_paths(total, s, r, q, w)
    expected, _ = _sparse_stop_paths(total, np.arange(s), r, q, w)
    assert np.array_equal(np.isinf(dist), np.isinf(expected))
    finite = np.isfinite(expected)
    assert np.allclose(dist[finite], expected[finite], rtol=1e-12, atol=1e-6)
    edge = {}
    for a, b, length in zip(r.tolist(), q.tolist(), w.tolist(), strict=True):
        for key in ((a, b), (b, a)):
            edge[key] = min(edge.get(key, math.inf), max(length, 1e-9))
    for a in range(s):
        for b in range(total):
            if a == b or not finite[a, b]:
                continue
            nodes = _walk(pred, a, b, total + 1)
            walked = sum(edge[(u, v)] for u, v in itertools.pairwise(nodes))
            assert math.isclose(walked, dist[a, b], rel_tol=1e-9, abs_tol=1e-6), (nodes, walked, dist[a, b])


@settings(max_examples=200, deadline=None)
@given(worlds(), st.integers(0, 5), st.sampled_from([2.0, 5.0, 11.0]))
def test_a_keepout_added_by_update_is_the_rebuilt_world(world, split: int, margin: float) -> None:  # type: ignore[no-untyped-def]
    """A no-fly zone announced in flight updates the corner graph (issue 21, item 3): the same
    corners, neighbours and visible pairs, in the same order, as building the world afresh."""
    from umca.modules.path_planning import with_keepouts

    keepouts, stops = world
    k = min(split, len(keepouts))
    updated = with_keepouts(build_free_space(keepouts[:k], margin), keepouts[k:])
    rebuilt = build_free_space(keepouts, margin)
    assert updated.keepouts == rebuilt.keepouts and updated.clearance_m == rebuilt.clearance_m
    for name in ("corners", "corner_prev", "corner_next"):
        assert np.array_equal(getattr(updated, name), getattr(rebuilt, name)), name
    for got, want in zip(updated.corner_edges, rebuilt.corner_edges, strict=True):
        assert np.array_equal(got, want)
    a, b = connect_stops(updated, stops), connect_stops(rebuilt, stops)
    assert np.array_equal(a.distance, b.distance) and np.array_equal(a.predecessors, b.predecessors)


def _assert_same_graph(got, want, limit: int) -> None:
    """Same reachability and distances as a rebuild; every predecessor chain a tight way of that
    length from its stop (ties may pick another corner than the rebuild does)."""
    assert np.array_equal(np.isinf(got.distance), np.isinf(want.distance))
    finite = np.isfinite(want.distance)
    assert np.allclose(got.distance[finite], want.distance[finite], rtol=1e-9, atol=1e-6)
    assert np.array_equal(got.clear, want.clear) and np.array_equal(got.node_points, want.node_points)
    for a in range(len(got.points)):
        for b in range(len(got.points)):
            if a != b and finite[a, b]:
                nodes = _walk(got.predecessors, a, b, limit)
                walked = sum(math.dist(got.node_points[u], got.node_points[v]) for u, v in itertools.pairwise(nodes))
                assert walked == pytest.approx(want.distance[a, b], rel=1e-9, abs=1e-6), (a, b, nodes)


@st.composite
def replans(draw):  # type: ignore[no-untyped-def]
    """A world, the stops of a first plan, and a replan's: a new start, some stops kept (in another
    order), some left out, new ones anywhere, on an old one, or in a corner's band (inside the polygon
    circumscribing the margin, where a stop can be a shorter way past the corner than the corners)."""
    keepouts, stops = draw(worlds())
    margin = draw(st.sampled_from([2.0, 5.0, 11.0]))
    space = build_free_space(keepouts, margin)
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kept = [p for p in stops[1:] if draw(st.booleans())]
    kept = [kept[k] for k in rng.permutation(len(kept))]
    fresh = []
    for _ in range(draw(st.integers(0, 3))):
        where = draw(st.sampled_from(["anywhere", "old stop", "corner band"]))
        if where == "old stop":
            fresh.append(stops[int(rng.integers(len(stops)))])
        elif where == "corner band" and space.corner_count:
            k = int(rng.integers(space.corner_count))
            inward = space.corners[k] - (space.corner_prev[k] + space.corner_next[k]) / 2  # neighbours' points
            fresh.append(tuple(space.corners[k] - inward / max(np.hypot(*inward), 1e-9) * margin * rng.uniform(0, 0.2)))
        else:
            fresh.append(tuple(rng.uniform(0, 200, 2)))
    new = kept + fresh
    new = [tuple(rng.uniform(0, 200, 2))] + [new[k] for k in rng.permutation(len(new))]
    return space, stops, new


@settings(max_examples=300, deadline=None)
@given(replans())
def test_a_replans_stop_graph_from_the_last_one_is_the_rebuilt_one(replan) -> None:  # type: ignore[no-untyped-def]
    """Issue 21, item 3: a replan keeps the rows of the stops it shares with the last plan and
    connects only the new ones (the vehicle's position, a new target); the result is the graph
    built afresh."""
    space, first, second = replan
    previous = connect_stops(space, first)
    incremental = connect_stops(space, second, previous)
    _assert_same_graph(incremental, connect_stops(space, second), len(incremental.node_points) + 1)
    # ... and again from that one (a chain of replans each starting from the last)
    third = [second[-1], *second[1:-1], first[0]]
    _assert_same_graph(connect_stops(space, third, incremental), connect_stops(space, third),
                       len(incremental.node_points) + 1)


def test_a_new_stop_in_a_corners_band_shortens_the_kept_ways() -> None:
    """A new stop can be a way between two kept ones shorter than any the last graph had: inside
    the polygon that circumscribes a corner's round margin (5.15 m from the corner, the polygon's
    edge 5.47 m at its vertices), A and B each see it, not each other. The kept rows take the way by
    it (without that, A to B keeps the old way round the polygon, 6 cm longer)."""
    space = build_free_space([keepout("O1", square(50, 0, 10))], MARGIN)
    home, a, b, band = (0.0, 50.0), (30.9, 5.25), (44.75, 19.1), (36.36, 13.64)
    previous = connect_stops(space, [home, a, b])
    incremental = connect_stops(space, [home, a, b, band], previous)
    rebuilt = connect_stops(space, [home, a, b, band])
    assert rebuilt.clear.all() and previous.distance[1, 2] > math.dist(a, b) + 0.01  # no straight way
    assert rebuilt.distance[1, 2] < previous.distance[1, 2] - 0.03
    assert incremental.path(1, 2) == [a, band, b]
    _assert_same_graph(incremental, rebuilt, len(rebuilt.node_points) + 1)
