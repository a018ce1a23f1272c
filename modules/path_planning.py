"""PPM geometry: collision-free shortest paths among inflated obstacles and no-fly zones.

The paper routes through obstacle corners; we do it exactly: shortest paths on the reduced
visibility graph of the inflated polygons' convex corners (the only places a shortest path can
bend), solved with Dijkstra.

Clearance, precisely. For a safety margin ``m`` every node and every edge of the graph keeps a
distance of at least ``m + slack/2`` from every original polygon (checked with exact
segment-to-polygon distances, not with buffered approximations), so any route built from it clears
``m``. Corners are the vertices of a polygon that circumscribes the round buffer of radius
``m + slack``, so routes hug the margin closely.

The corner graph (corners and the visibility among them) depends only on the world, and is built
once per world (:func:`build_free_space`); stops are connected to it per query
(:func:`connect_stops`), which is what makes in-flight replanning cheap.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely

from umca.modules.mission import Point, Polygon

QUAD_SEGS = 2  # arc segments per quarter circle of the inflated corners


def slack_for(margin_m: float) -> float:
    """Extra clearance beyond the margin that absorbs floating-point error at tangent corners."""
    return max(0.05, 0.01 * margin_m)


@dataclass(frozen=True, slots=True)
class Keepout:
    """One polygon the route must keep ``margin_m`` away from (obstacle or no-fly zone)."""

    id: str
    kind: str  # "obstacle" | "no-fly zone"
    polygon: Polygon


@dataclass(frozen=True, eq=False)
class FreeSpace:
    """The world as the router sees it: keep-outs, their corners and the corner visibility graph."""

    keepouts: tuple[Keepout, ...]
    margin_m: float
    clearance_m: float  # what every graph node and edge keeps from every keep-out
    originals: np.ndarray  # shapely polygons, one per keep-out
    tree: shapely.STRtree | None
    corners: np.ndarray  # (C, 2) float64
    corner_prev: np.ndarray  # (C, 2) neighbouring ring vertices, for the tangency test
    corner_next: np.ndarray
    corner_edges: tuple[np.ndarray, np.ndarray, np.ndarray]  # (i, j, length) visible corner pairs

    @property
    def corner_count(self) -> int:
        return len(self.corners)

    def blocked(self, segments: np.ndarray) -> np.ndarray:
        """For ``(N, 2, 2)`` segments, True where a segment comes closer than the clearance."""
        hit = np.zeros(len(segments), dtype=bool)
        if self.tree is None or len(segments) == 0:
            return hit
        lines = shapely.linestrings(segments)
        pairs = self.tree.query(lines, predicate="dwithin", distance=self.clearance_m)
        hit[pairs[0]] = True
        return hit

    def points_clear(self, points: np.ndarray) -> np.ndarray:
        """True where a point keeps the clearance from every keep-out."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        ok = np.ones(len(pts), dtype=bool)
        if self.tree is None or len(pts) == 0:
            return ok
        pairs = self.tree.query(shapely.points(pts), predicate="dwithin", distance=self.clearance_m)
        ok[pairs[0]] = False
        return ok

    def nearest_keepouts(self, point: Point, within_m: float) -> list[Keepout]:
        """The keep-outs within ``within_m`` of ``point``, nearest first."""
        if self.tree is None:
            return []
        idx = self.tree.query(shapely.Point(point), predicate="dwithin", distance=within_m)
        dists = shapely.distance(self.originals[idx], shapely.Point(point))
        return [self.keepouts[i] for i in idx[np.argsort(dists)]]


def _circumscribed_buffer(polygon: shapely.Polygon, radius: float) -> shapely.Polygon:
    """A polygon containing the round buffer of ``radius`` whose boundary keeps ``radius`` from it,
    for a concave ``polygon`` (:func:`_circumscribed_buffers` does the convex ones at once).

    Built as the Minkowski sum is: the polygon, a ``2 radius`` wide rectangle along each edge,
    and at each vertex a regular polygon circumscribing the circle. (GEOS's own round buffer
    cannot be scaled into a circumscribing one: it spans a small fillet with one chord of up
    to 1.5 angle quanta, whose middle then comes up to 10% inside the margin.)
    """
    ring = shapely.get_coordinates(polygon.exterior)
    gon = _gon(radius)
    a, b = ring[:-1], ring[1:]
    d = b - a
    d /= np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)[:, None]
    n = np.column_stack([-d[:, 1], d[:, 0]]) * radius
    rects = shapely.polygons(np.stack([a + n, b + n, b - n, a - n], axis=1))
    gons = shapely.polygons(a[:, None, :] + gon[None, :, :])
    merged = shapely.union_all(np.concatenate([[polygon], rects, gons]))
    return shapely.simplify(merged, 0.0) if isinstance(merged, shapely.Polygon) else merged


def _circumscribed_buffers(originals: np.ndarray, radius: float) -> np.ndarray:
    """:func:`_circumscribed_buffer` of each polygon; the convex ones (most obstacles) in one
    vectorised hull: their Minkowski sum with the gon is the hull of every vertex plus every gon
    vertex (GEOS calls per polygon were most of the world stage)."""
    if radius <= 0 or len(originals) == 0:
        return originals
    out = np.empty(len(originals), dtype=object)
    convex = shapely.area(originals) >= shapely.area(shapely.convex_hull(originals)) * (1 - 1e-9)
    idx = np.flatnonzero(convex)
    if len(idx):
        gon = _gon(radius)
        coords, owner = shapely.get_coordinates(shapely.get_exterior_ring(originals[idx]), return_index=True)
        last = np.r_[owner[1:] != owner[:-1], True]  # each ring's closing vertex repeats its first
        coords, owner = coords[~last], owner[~last]
        points = (coords[:, None, :] + gon[None, :, :]).reshape(-1, 2)
        out[idx] = shapely.convex_hull(shapely.multipoints(points, indices=np.repeat(owner, len(gon))))
    for i in np.flatnonzero(~convex):
        out[i] = _circumscribed_buffer(originals[i], radius)
    return out


def _gon(radius: float) -> np.ndarray:
    """The regular polygon circumscribing a circle of ``radius`` about the origin."""
    sides = 4 * QUAD_SEGS
    angles = (2 * np.arange(sides) + 1) * np.pi / sides
    return np.column_stack([np.cos(angles), np.sin(angles)]) * (radius / math.cos(math.pi / sides))


def _tangent_at(origin: np.ndarray, prev: np.ndarray, nxt: np.ndarray, other: np.ndarray) -> np.ndarray:
    """True where the line origin->other leaves both ring neighbours on one side (a tangent)."""
    d = other - origin
    a = prev - origin
    b = nxt - origin
    ca = d[..., 0] * a[..., 1] - d[..., 1] * a[..., 0]
    cb = d[..., 0] * b[..., 1] - d[..., 1] * b[..., 0]
    return ca * cb >= -1e-9


def _inflated_corners(originals: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The convex corners of each keep-out inflated by ``radius``, in the keep-outs' order, with
    their ring neighbours (for the tangency test), every ring at once (a corner is convex where
    the turn from its neighbours has the ring's own orientation)."""
    if len(originals) == 0:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2))
    parts = shapely.get_parts(_circumscribed_buffers(originals, radius))
    coords, owner = shapely.get_coordinates(shapely.get_exterior_ring(parts), return_index=True)
    closing = np.r_[owner[1:] != owner[:-1], True]  # each ring's last vertex repeats its first
    pts, owner = coords[~closing], owner[~closing]
    starts = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
    sizes = np.diff(np.r_[starts, len(pts)])
    first, size = np.repeat(starts, sizes), np.repeat(sizes, sizes)
    k = np.arange(len(pts)) - first
    prev = pts[first + (k - 1) % size]
    nxt = pts[first + (k + 1) % size]
    cross = (pts[:, 0] - prev[:, 0]) * (nxt[:, 1] - pts[:, 1]) - (pts[:, 1] - prev[:, 1]) * (nxt[:, 0] - pts[:, 0])
    area2 = np.add.reduceat(pts[:, 0] * nxt[:, 1] - nxt[:, 0] * pts[:, 1], starts)
    convex = cross * np.repeat(np.sign(area2), sizes) > 1e-12
    return pts[convex], prev[convex], nxt[convex]


def build_free_space(keepouts: Sequence[Keepout], margin_m: float) -> FreeSpace:
    """Inflate the keep-outs, find the usable corners and the visibility among them."""
    slack = slack_for(margin_m)
    clearance = margin_m + slack / 2
    # One ring each (a plain coordinate list would need equal vertex counts across polygons).
    originals = (shapely.polygons([shapely.linearrings(k.polygon) for k in keepouts]) if keepouts
                 else np.empty(0, dtype=object))
    tree = shapely.STRtree(originals) if len(originals) else None
    corners, prev, nxt = _inflated_corners(originals, margin_m + slack)
    space = FreeSpace(tuple(keepouts), margin_m, clearance, originals, tree, corners, prev, nxt,
                      (np.zeros(0, int), np.zeros(0, int), np.zeros(0)))
    usable = space.points_clear(corners)  # corners swallowed by a neighbouring keep-out are useless
    corners, prev, nxt = corners[usable], prev[usable], nxt[usable]
    edges = _corner_visibility(space, corners, prev, nxt)
    return FreeSpace(tuple(keepouts), margin_m, clearance, originals, tree, corners, prev, nxt, edges)


def with_keepouts(space: FreeSpace, added: Sequence[Keepout]) -> FreeSpace:
    """``space`` with ``added`` keep-outs (a no-fly zone announced in flight) at the same margin: the
    very world :func:`build_free_space` makes of ``space.keepouts + added``, by an update instead of a
    rebuild. The corners the new keep-outs swallow are dropped, theirs added; the visible corner
    pairs are kept unless a new keep-out blocks them, and only pairs with a new corner are tested
    against every keep-out (the rebuild tests every pair against every one). The arrays come out in
    the rebuild's order, so that everything downstream is the same (``tests/modules/test_path_planning.py``)."""
    if not added:
        return space
    margin_m, clearance = space.margin_m, space.clearance_m
    new_originals = shapely.polygons([shapely.linearrings(k.polygon) for k in added])
    originals = np.concatenate([space.originals, new_originals])
    tree = shapely.STRtree(originals)
    new_tree = shapely.STRtree(new_originals)
    corners, prev, nxt = _inflated_corners(new_originals, margin_m + slack_for(margin_m))
    # Old corners stay unless a new keep-out swallows them; new ones must be clear of every keep-out.
    old_kept = np.ones(space.corner_count, dtype=bool)
    if space.corner_count:
        old_kept[new_tree.query(shapely.points(space.corners), predicate="dwithin", distance=clearance)[0]] = False
    everything = FreeSpace(tuple(space.keepouts) + tuple(added), margin_m, clearance, originals, tree,
                           corners, prev, nxt, (np.zeros(0, int), np.zeros(0, int), np.zeros(0)))
    new_kept = everything.points_clear(corners)
    all_corners = np.concatenate([space.corners[old_kept], corners[new_kept]])
    all_prev = np.concatenate([space.corner_prev[old_kept], prev[new_kept]])
    all_next = np.concatenate([space.corner_next[old_kept], nxt[new_kept]])
    # The old visible pairs, renumbered, unless a new keep-out comes between.
    renumber = np.cumsum(old_kept) - 1
    i, j, _ = space.corner_edges
    both = old_kept[i] & old_kept[j]
    i, j = renumber[i[both]], renumber[j[both]]
    if len(i) and len(new_originals):
        segments = np.stack([all_corners[i], all_corners[j]], axis=1)
        hit = np.zeros(len(i), dtype=bool)
        hit[new_tree.query(shapely.linestrings(segments), predicate="dwithin", distance=clearance)[0]] = True
        i, j = i[~hit], j[~hit]
    # Pairs with a new corner: the rebuild's tangency and visibility tests.
    n_old, n = int(old_kept.sum()), len(all_corners)
    a, b = np.triu_indices(n, k=1)
    fresh = b >= n_old
    a, b = a[fresh], b[fresh]
    keep = _tangent_at(all_corners[a], all_prev[a], all_next[a], all_corners[b]) & \
        _tangent_at(all_corners[b], all_prev[b], all_next[b], all_corners[a])
    a, b = a[keep], b[keep]
    world = FreeSpace(everything.keepouts, margin_m, clearance, originals, tree, all_corners, all_prev, all_next,
                      (np.zeros(0, int), np.zeros(0, int), np.zeros(0)))
    if len(a):
        visible = ~world.blocked(np.stack([all_corners[a], all_corners[b]], axis=1))
        a, b = a[visible], b[visible]
    i, j = np.concatenate([i, a]), np.concatenate([j, b])
    order = np.lexsort((j, i))  # the rebuild's (np.triu_indices) order
    i, j = i[order], j[order]
    edges = (i, j, np.hypot(*(all_corners[i] - all_corners[j]).T))
    return FreeSpace(world.keepouts, margin_m, clearance, originals, tree, all_corners, all_prev, all_next, edges)


def _corner_visibility(space: FreeSpace, corners: np.ndarray, prev: np.ndarray,
                       nxt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = len(corners)
    if n < 2:
        return (np.zeros(0, int), np.zeros(0, int), np.zeros(0))
    i, j = np.triu_indices(n, k=1)
    ci, cj = corners[i], corners[j]
    # A shortest path only bends at a corner it is tangent to, at both ends.
    keep = _tangent_at(ci, prev[i], nxt[i], cj) & _tangent_at(cj, prev[j], nxt[j], ci)
    i, j = i[keep], j[keep]
    segments = np.stack([corners[i], corners[j]], axis=1)
    visible = ~space.blocked(segments)
    i, j = i[visible], j[visible]
    return (i, j, np.hypot(*(corners[i] - corners[j]).T))


@dataclass(frozen=True, eq=False)
class StopGraph:
    """Shortest paths between the stops of one query (start first), over the corner graph."""

    points: np.ndarray  # (S, 2) the stops, in the order given
    distance: np.ndarray  # (S, S) shortest obstacle-aware distances (inf = no path)
    predecessors: np.ndarray  # (S, S + C) Dijkstra predecessors from each stop
    node_points: np.ndarray  # (S + C, 2) stops then corners
    clear: np.ndarray  # (S,) stop keeps the clearance
    component: np.ndarray  # (S,) connected-component label of each stop
    # What a later query in the same world starts from (:func:`connect_stops`'s ``previous``):
    space: FreeSpace | None = None
    node_distance: np.ndarray | None = None  # (S, S + C) distances from each stop to every node
    stop_edges: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # visible stop-stop/stop-corner pairs

    def path(self, a: int, b: int) -> list[Point]:
        """The polyline from stop ``a`` to stop ``b`` (both included)."""
        if not math.isfinite(self.distance[a, b]):
            raise ValueError(f"no path from stop {a} to stop {b}")
        nodes = [b]
        while nodes[-1] != a:
            nodes.append(int(self.predecessors[a, nodes[-1]]))
        return [(float(self.node_points[k, 0]), float(self.node_points[k, 1])) for k in reversed(nodes)]


def connect_stops(space: FreeSpace, stops: Sequence[Point], previous: StopGraph | None = None) -> StopGraph:
    """Connect the stops to the corner graph and solve all stop-to-stop shortest paths.

    ``previous``: the graph of an earlier query in the same ``space`` (the plan before a replan). The
    stops it shares with this query (by position; the first stop, the start, is always new) keep
    their rows; only the new ones are connected and solved (:func:`_reconnected`): a priority change
    connects the vehicle's position, a new target that and one more."""
    pts = np.asarray(stops, dtype=np.float64).reshape(-1, 2)
    if previous is not None and previous.space is space and previous.node_distance is not None:
        return _reconnected(space, previous, pts)
    s, c = len(pts), space.corner_count
    clear = space.points_clear(pts)
    a, b = _stop_pairs(space, pts, clear, np.arange(s))
    dist, pred = stop_paths(s + c, s, *_all_edges(space, s, a, b, _node_points(space, pts)))
    return _stop_graph(space, pts, dist, pred, clear, a, b)


def _node_points(space: FreeSpace, pts: np.ndarray) -> np.ndarray:
    return np.concatenate([pts, space.corners]) if space.corner_count else pts


def _stop_pairs(space: FreeSpace, pts: np.ndarray, clear: np.ndarray,
                fresh: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The visible pairs (a, b), a < b, of stops and corners with at least one end in ``fresh``
    (stop indices, ascending); corners are numbered after the stops."""
    s, c = len(pts), space.corner_count
    is_fresh = np.zeros(s, dtype=bool)
    is_fresh[fresh] = True
    # stop <-> stop
    si, sj = np.triu_indices(s, k=1)
    either = is_fresh[si] | is_fresh[sj]
    si, sj = si[either], sj[either]
    # stop <-> corner, only where tangent at the corner; a stop between the round margin and the
    # circumscribing polygon (clear, yet inside an inflated keep-out) keeps every corner edge: a
    # shortest path to it may leave a corner the way it came (the test's falsifying example: a
    # 144 m detour for a 78 m path).
    sc_s, sc_c = np.meshgrid(fresh, np.arange(c), indexing="ij")
    sc_s, sc_c = sc_s.ravel(), sc_c.ravel()
    if c:
        tangent = _tangent_at(space.corners[sc_c], space.corner_prev[sc_c], space.corner_next[sc_c], pts[sc_s])
        keep = tangent | _inside_inflated(space, pts[fresh])[np.searchsorted(fresh, sc_s)]
        sc_s, sc_c = sc_s[keep], sc_c[keep]
    a = np.concatenate([si, sc_s])
    b = np.concatenate([sj, sc_c + s])
    node_points = _node_points(space, pts)
    usable = clear[a] & np.where(b < s, clear[np.minimum(b, s - 1)], True)
    a, b = a[usable], b[usable]
    visible = ~space.blocked(np.stack([node_points[a], node_points[b]], axis=1))
    return a[visible], b[visible]


def _all_edges(space: FreeSpace, s: int, a: np.ndarray, b: np.ndarray,
               node_points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The corner graph's edges (renumbered after ``s`` stops) and the stop pairs (a, b)."""
    w = np.hypot(*(node_points[a] - node_points[b]).T)
    ci, cj, cw = space.corner_edges
    return np.concatenate([ci + s, a]), np.concatenate([cj + s, b]), np.concatenate([cw, w])


def _stop_graph(space: FreeSpace, pts: np.ndarray, dist: np.ndarray, pred: np.ndarray, clear: np.ndarray,
                a: np.ndarray, b: np.ndarray) -> StopGraph:
    s = len(pts)
    node_points = _node_points(space, pts)
    stop_dist = dist[:, :s].copy()
    np.fill_diagonal(stop_dist, 0.0)
    component = np.isfinite(stop_dist).argmax(axis=1)  # the first stop each one can reach
    edges = (a, b, np.hypot(*(node_points[a] - node_points[b]).T))
    return StopGraph(pts, stop_dist, pred, node_points, clear, component, space, dist, edges)


def _reconnected(space: FreeSpace, previous: StopGraph, pts: np.ndarray) -> StopGraph:
    """:func:`connect_stops` of ``pts`` from ``previous`` (same space): the visible pairs of the
    stops kept are reused (the visibility tests are most of the cost), and so are their rows, but for
    a row whose shortest ways pass a stop left out (the old start, on a tie at the same point as
    home): that one is solved again, with the new stops.

    Exact: a shortest path between two kept stops either avoids the new stops (its length is
    the kept one) or passes one, f, first: d(a, x) = d(f, a) + d(f, x), both from f's own solve
    (the graph is undirected). Where the way by f is shorter, x's predecessor is f's, and f's is the
    node after f on f's way to a; so every predecessor step stays tight and each chain ends at
    its stop (``tests/modules/test_path_planning.py`` checks the result against a rebuild)."""
    assert previous.node_distance is not None and previous.stop_edges is not None
    s, c = len(pts), space.corner_count
    total = s + c
    old_of = _shared_stops(previous.points, pts)
    new_of_old = np.full(len(previous.points), -1, dtype=np.int64)
    new_of_old[old_of[old_of >= 0]] = np.flatnonzero(old_of >= 0)
    nodemap = np.concatenate([new_of_old, np.arange(s, total)])  # old node -> new node (-1: left out)
    old_cols = np.flatnonzero(nodemap >= 0)
    fresh = np.flatnonzero(old_of < 0)
    kept = np.flatnonzero(old_of >= 0)
    kept_pred = previous.predecessors[np.ix_(old_of[kept], old_cols)]
    through_gone = (kept_pred >= 0) & (nodemap[np.maximum(kept_pred, 0)] < 0)
    tainted = through_gone.any(axis=1)
    kept, kept_pred = kept[~tainted], kept_pred[~tainted]
    solved = np.flatnonzero(np.isin(np.arange(s), kept, invert=True))  # new stops and tainted rows
    dist = np.full((s, total), np.inf)
    pred = np.full((s, total), NO_PREDECESSOR, dtype=np.int32)
    dist[np.ix_(kept, nodemap[old_cols])] = previous.node_distance[np.ix_(old_of[kept], old_cols)]
    pred[np.ix_(kept, nodemap[old_cols])] = np.where(kept_pred >= 0, nodemap[np.maximum(kept_pred, 0)],
                                                     NO_PREDECESSOR)
    clear = np.zeros(s, dtype=bool)
    shared = old_of >= 0
    clear[shared] = previous.clear[old_of[shared]]
    clear[fresh] = space.points_clear(pts[fresh])
    # The kept stop pairs, renumbered, and the new stops' own.
    oa, ob, _ = previous.stop_edges
    both = (nodemap[oa] >= 0) & (nodemap[ob] >= 0)
    na, nb = _stop_pairs(space, pts, clear, fresh)
    a = np.concatenate([nodemap[oa[both]], na])
    b = np.concatenate([nodemap[ob[both]], nb])
    s_dist, s_pred = stop_paths(total, s, *_all_edges(space, s, a, b, _node_points(space, pts)), sources=solved)
    dist[solved], pred[solved] = s_dist, s_pred
    if len(kept) and len(fresh):
        rows = np.searchsorted(solved, fresh)
        _through_fresh(dist, pred, kept, fresh, s_dist[rows], s_pred[rows])
    return _stop_graph(space, pts, dist, pred, clear, a, b)


def _shared_stops(old: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """For each stop of ``pts``, the index of the same point among ``old`` (each used once), -1 for
    a new one; the first of each (the start) is always new."""
    where: dict[tuple[float, float], list[int]] = {}
    for k in range(len(old) - 1, 0, -1):
        where.setdefault((float(old[k, 0]), float(old[k, 1])), []).append(k)
    old_of = np.full(len(pts), -1, dtype=np.int64)
    for j in range(1, len(pts)):
        same = where.get((float(pts[j, 0]), float(pts[j, 1])))
        if same:
            old_of[j] = same.pop()
    return old_of


SHORTER_BY_M = 1e-9  # a way by a new stop must be shorter than this to replace the kept one
THROUGH_FRESH_CELLS = 2_000_000  # floats (16 MB) of a -> f -> x ways held at once


def _through_fresh(dist: np.ndarray, pred: np.ndarray, kept: np.ndarray, fresh: np.ndarray,
                   f_dist: np.ndarray, f_pred: np.ndarray) -> None:
    """The kept stops' rows, shortened where a way by a new stop is shorter (in place)."""
    total = dist.shape[1]
    # The way a -> f -> x for every (new stop f, kept stop a, node x), a few new stops at a time so
    # that a replan of a large mission with many new stops stays within THROUGH_FRESH_CELLS floats.
    shorter = np.full((len(kept), total), np.inf)
    best = np.zeros((len(kept), total), dtype=np.int64)
    step = max(1, THROUGH_FRESH_CELLS // max(1, len(kept) * total))
    for lo in range(0, len(fresh), step):
        via = f_dist[lo:lo + step, kept][:, :, None] + f_dist[lo:lo + step, None, :]
        k = via.argmin(axis=0)
        v = np.take_along_axis(via, k[None], axis=0)[0]
        won = v < shorter  # strictly: on a tie the earlier new stop, as one argmin over all would
        shorter[won], best[won] = v[won], k[won] + lo
    better = shorter < dist[kept] - SHORTER_BY_M
    if not better.any():
        return
    rows = dist[kept]
    rows[better] = shorter[better]
    dist[kept] = rows
    new_pred = f_pred[best, np.arange(total)[None, :]]  # x's predecessor on f's way to x
    # ... and f's own predecessor from a: the node after f on f's way to a.
    for k, f in enumerate(fresh):
        at_f = better[:, f] & (best[:, f] == k)
        if at_f.any():
            new_pred[at_f, f] = _first_hops(f_pred[k], f)[kept[at_f]]
    prow = pred[kept]
    prow[better] = new_pred[better]
    pred[kept] = prow


def _first_hops(parents: np.ndarray, root: int) -> np.ndarray:
    """For each node, the node next to ``root`` on root's shortest way to it (itself if adjacent)."""
    node = np.arange(len(parents))
    up = parents.copy()
    climbing = (up != root) & (up >= 0)
    for _ in range(len(parents)):
        if not climbing.any():
            break
        node[climbing] = up[climbing]
        up = parents[node]
        climbing = (up != root) & (up >= 0)
    else:
        raise AssertionError(f"predecessor cycle {parents.tolist()} root {root}")
    return node


NO_PREDECESSOR = -9999  # as scipy.sparse.csgraph
# Up to this many (source, edge) pairs, relaxation rounds over the edge list beat loading scipy
# (~0.1-0.3 s of a command's start-up, benchmarks/cli_bench.py) and keep pace with its Dijkstra on
# paper-size missions (tens of nodes, a few hundred edges); beyond it, scipy's Dijkstra.
EDGE_LIST_PAIRS = 200_000


def stop_paths(total: int, s: int, r: np.ndarray, q: np.ndarray, w: np.ndarray,
               sources: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Shortest paths from nodes ``sources`` (``0..s-1`` by default) over the undirected graph of
    edges ``r``-``q`` of length ``w`` on ``total`` nodes: distances (sources, total), inf where none,
    and predecessors (sources, total), the smallest node index among equal ways in."""
    src = np.arange(s) if sources is None else np.asarray(sources, dtype=np.int64)
    s = len(src)
    if s * 2 * len(w) > EDGE_LIST_PAIRS:
        return _sparse_stop_paths(total, src, r, q, w)
    # Both directions, grouped by the node they lead to. A zero-length edge is kept a tiny length (as
    # for scipy) so that every predecessor is strictly nearer its source: no cycle of predecessors.
    length = np.maximum(np.concatenate([w, w]).astype(np.float64), 1e-9)
    frm, to = np.concatenate([r, q]), np.concatenate([q, r])
    order = np.lexsort((frm, to))
    frm, to, length = frm[order], to[order], length[order]
    dist = np.full((s, total), np.inf)
    dist[np.arange(s), src] = 0.0
    pred = np.full((s, total), NO_PREDECESSOR, dtype=np.int32)
    if len(to) == 0:
        return dist, pred
    starts = np.flatnonzero(np.concatenate(([True], to[1:] != to[:-1])))  # not np.unique: it loads numpy.ma
    heads = to[starts]
    # Bellman-Ford, every source at once: round k settles the shortest paths of k edges; a
    # visibility graph's shortest paths have few, so few rounds.
    every = len(heads) == total
    for _ in range(total):
        best = np.minimum.reduceat(dist[:, frm] + length, starts, axis=1)  # (source, head)
        now = dist if every else dist[:, heads]
        if not (best < now).any():
            break
        if every:
            np.minimum(dist, best, out=dist)
        else:
            dist[:, heads] = np.minimum(now, best)
    # The predecessor: the first node (smallest index) whose way in is the shortest.
    way_in = dist[:, frm] + length
    on_path = (way_in == dist[:, to]) & np.isfinite(way_in)  # none for a node out of reach (as scipy)
    candidates = np.where(on_path, frm, total)
    via = np.minimum.reduceat(candidates, starts, axis=1)
    found = via < total
    pred[:, heads] = np.where(found, via, NO_PREDECESSOR)
    pred[np.arange(s), src] = NO_PREDECESSOR
    return dist, pred


def _sparse_stop_paths(total: int, sources: np.ndarray, r: np.ndarray, q: np.ndarray,
                       w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from scipy.sparse import csr_matrix  # large graphs only: scipy takes a while to load
    from scipy.sparse.csgraph import dijkstra

    # Zero-length edges would vanish from a sparse matrix; keep them as a tiny positive length.
    graph = csr_matrix((np.maximum(w, 1e-9), (r, q)), shape=(total, total))
    return dijkstra(graph, directed=False, indices=sources, return_predecessors=True)


def _inside_inflated(space: FreeSpace, points: np.ndarray) -> np.ndarray:
    """True where a point is within the circumscribing polygon of some inflated keep-out."""
    inside = np.zeros(len(points), dtype=bool)
    if space.tree is None or len(points) == 0:
        return inside
    reach = (space.margin_m + slack_for(space.margin_m)) / math.cos(math.pi / (4 * QUAD_SEGS))
    pairs = space.tree.query(shapely.points(points), predicate="dwithin", distance=reach)
    inside[pairs[0]] = True
    return inside


def why_unreachable(space: FreeSpace, graph: StopGraph, stop: int, origin: int = 0) -> str:
    """A reason, in the operator's terms, why ``stop`` cannot be reached from ``origin``."""
    point = (float(graph.points[stop, 0]), float(graph.points[stop, 1]))
    if not graph.clear[stop]:
        near = space.nearest_keepouts(point, space.clearance_m)
        first = near[0]
        inside = shapely.contains_xy(space.originals[space.keepouts.index(first)], *point)
        if inside:
            return f"inside {first.kind} {first.id}"
        return f"within the {space.margin_m:g} m safety margin of {first.kind} {first.id}"
    enclosers = _enclosing_keepouts(space, point)
    if enclosers:
        return "enclosed by " + ", ".join(f"{k.kind} {k.id}" for k in enclosers)
    start = (float(graph.points[origin, 0]), float(graph.points[origin, 1]))
    trapped = _enclosing_keepouts(space, start)
    if trapped:  # the stop is fine; it is the start that is shut in
        return "the start is enclosed by " + ", ".join(f"{k.kind} {k.id}" for k in trapped)
    near = space.nearest_keepouts(point, 4 * space.clearance_m + 1.0)[:3]
    if near:  # cut off by several pieces together (or the world edge never closes)
        return "cut off by " + ", ".join(f"{k.kind} {k.id}" for k in near)
    return "no collision-free path"


def _enclosing_keepouts(space: FreeSpace, point: Point) -> list[Keepout]:
    """The keep-outs whose inflated union forms a ring around ``point`` (none if it is in no hole)."""
    if not space.keepouts:
        return []
    inflated = shapely.buffer(space.originals, space.clearance_m, quad_segs=4)
    union = shapely.union_all(inflated)
    parts = union.geoms if isinstance(union, shapely.MultiPolygon) else [union]
    p = shapely.Point(point)
    for part in parts:
        for hole in part.interiors:
            if shapely.Polygon(hole).contains(p):
                ring = shapely.LinearRing(hole)
                touching = shapely.intersects(inflated, ring.buffer(1e-6))
                return [k for k, t in zip(space.keepouts, touching, strict=True) if t]
    return []
