"""Coverage planning (issue 23): survey, search and corridor areas as flyable camera passes.

Pure: an area and the world (:class:`~umca.modules.path_planning.FreeSpace`) in, a
:class:`Coverage` out: the passes (straight lines flown with the camera on, in flying order), the
ways between them (around keep-outs, by the exact visibility routing of the point stops), the
camera's trigger distance, and what of the area cannot be covered and why.

- **survey**: boustrophedon sweep lines over the area minus its holes minus every keep-out's margin.
  Where holes or keep-outs split the lines, the area is cut into cells (a boustrophedon
  decomposition, line by line: a cell goes on while each of its lines meets exactly one of the
  next); each cell is flown as a snake, the cells in the order and from the ends that make the
  shortest way (exact for up to :data:`EXACT_CELLS` cells, greedy beyond). The sweep direction
  (``angle_deg=None``) is the one with the fewest passes and, among those, the shortest way.
- **search** (IAMSAR Vol. II patterns): expanding square from the datum, sector search (three
  equilateral triangles of the radius, the datum at every one's apex), parallel track over a
  square of the extent about the datum; legs cut where they cross a keep-out's margin.
- **corridor**: lines parallel to a polyline across its width, flown back and forth.

Angles are bearings, degrees clockwise from north (local ``y``), as an operator reads a map.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely

from umca.modules.mission import Area, CorridorArea, Point, SearchArea, SurveyArea
from umca.modules.path_planning import FreeSpace, connect_stops

EXACT_CELLS = 7  # cells ordered exactly (every order and end, dynamic programming) up to this many
ANGLE_STEP_DEG = 5.0  # auto sweep: every this many degrees, and every edge of the area
CLIPPED_BEARINGS = 8  # auto sweep: the bearings with the fewest lines, clipped to count their passes
ROUTED_BEARINGS = 2  # ... and of those, the ones with the fewest passes routed in full
MIN_PASS_M = 0.5  # a clipped line shorter than this is no pass (a graze of a corner)
ARC_SEGMENTS = 16  # quarter-circle segments of the margin buffers that clip the lines


@dataclass(frozen=True, slots=True)
class Pass:
    """One straight line flown with the camera on, from ``a`` to ``b``."""

    a: Point
    b: Point
    cell: int  # which cell of the area (survey), 0 for search and corridor
    line: int  # which sweep line (its rank across the area)

    @property
    def length_m(self) -> float:
        return math.dist(self.a, self.b)


@dataclass(frozen=True, slots=True)
class Coverage:
    """An area's passes in flying order and the ways between them.

    ``ways[k]`` leads from the end of ``passes[k]`` to the start of ``passes[k + 1]`` (both
    included); ``lost`` is how much of the area (m²) lies within each keep-out's margin, by id."""

    area_id: str
    kind: str
    passes: tuple[Pass, ...]
    ways: tuple[tuple[Point, ...], ...]
    spacing_m: float  # between neighbouring lines
    trigger_m: float  # between photos along a pass (0: no camera)
    footprint_m: tuple[float, float]  # (across, along) one photo's ground footprint, (0, 0) without a camera
    altitude_m: float | None  # the area's own flying altitude, if it has one
    angle_deg: float  # the sweep bearing (survey, parallel track), else the first leg's
    area_m2: float  # what the operator asked to cover (holes left out)
    lost: dict[str, float]
    outline: shapely.Geometry  # the area itself (holes left out), for a replan's accounting

    @property
    def entry(self) -> Point:
        return self.passes[0].a

    @property
    def exit(self) -> Point:
        return self.passes[-1].b

    @property
    def pass_m(self) -> float:
        return sum(p.length_m for p in self.passes)

    @property
    def way_m(self) -> float:
        return sum(_polyline_m(w) for w in self.ways)

    @property
    def length_m(self) -> float:
        """From the first pass's start to the last one's end."""
        return self.pass_m + self.way_m

    @property
    def turns(self) -> int:
        """Changes of pass: every way between two passes is one turn (as Fields2Cover counts them)."""
        return len(self.ways)

    @property
    def lost_fraction(self) -> float:
        return sum(self.lost.values()) / self.area_m2 if self.area_m2 > 0 else 0.0

    def path(self) -> list[Point]:
        """The whole polyline: every pass and every way."""
        points: list[Point] = [self.passes[0].a, self.passes[0].b]
        for way, nxt in zip(self.ways, self.passes[1:], strict=True):
            points += [*way[1:-1], nxt.a, nxt.b]
        return points

    def footprints(self, first: int = 0, last: int | None = None) -> shapely.Geometry:
        """The ground the camera sees along the passes ``first:last`` (each pass's swath, one
        footprint longer)."""
        return _footprints(self.passes[first:last], self.footprint_m)


def surveyable(coverage: Coverage, space: FreeSpace) -> shapely.Geometry:
    """What of the area can be covered in ``space``: the area (holes left out) less every
    keep-out's margin. The denominator of the coverage figure."""
    return shapely.difference(coverage.outline, _margins(space)) if len(space.originals) else coverage.outline


def covered_fraction(footprints: Sequence[Sequence[Point]], region: shapely.Geometry) -> float:
    """The share of ``region`` the photos' ground footprints (each a polygon) cover, together."""
    if region.area <= 0:
        return 1.0
    shapes = [shapely.Polygon(f) for f in footprints if len(f) >= 3]
    seen = shapely.union_all(shapes) if shapes else shapely.Polygon()
    return float(shapely.intersection(seen, region).area / region.area)


class CoverageFailure(ValueError):
    """An area that yields no pass: what the goal tree names as the area's failure."""


def plan_area(area: Area, space: FreeSpace, *, altitude_m: float) -> Coverage:
    """The coverage of ``area`` in ``space`` (its keep-outs and clearance); ``altitude_m`` is the
    mission's cruise altitude, used where the area sets none."""
    spacing = area.spacing_m if isinstance(area, SearchArea) else area.line_spacing(area.flight_altitude(altitude_m))
    if not spacing > 0:  # the mission file's parser refuses these; a caller may not have used it
        raise CoverageFailure(f"area {area.id}: no line spacing (a camera or footprint with less than 100 % "
                              f"side overlap, or spacing_m > 0)")
    if isinstance(area, SurveyArea):
        return plan_survey(area, space, altitude_m=altitude_m)
    if isinstance(area, SearchArea):
        return plan_search(area, space, altitude_m=altitude_m)
    return plan_corridor(area, space, altitude_m=altitude_m)


@dataclass(frozen=True, slots=True)
class Remainder:
    """What is left of an area after a replan in flight (:func:`remaining`)."""

    coverage: Coverage | None  # None: nothing left to fly
    newly_lost_m2: float  # of the area, not yet photographed, now within a (new) keep-out's margin
    lost_by: dict[str, float]  # that, by keep-out id


def remaining(coverage: Coverage, done: int, space: FreeSpace) -> Remainder:
    """The passes after the first ``done`` (flown: never flown again), cut where they now cross a
    keep-out's margin (a zone announced in flight), in the same order, the ways routed again; passes
    a new zone walls off from the others are left out (``lost[SHUT_IN]``).

    The area newly lost is the part of the area within the new margins that the passes flown have
    not photographed already."""
    todo = coverage.passes[done:]
    near = space.blocked(np.array([(p.a, p.b) for p in todo], dtype=np.float64).reshape(-1, 2, 2))
    margins = _margins(space) if near.any() else shapely.Polygon()
    rest = [q for p, cut in zip(todo, near, strict=True)  # only the passes a margin reaches are cut
            for q in ([Pass(r.a, r.b, p.cell, p.line) for r in _cut([p.a, p.b], margins, p.line)] if cut else [p])]
    shut_m = 0.0
    try:
        ways = _routed(tuple((p.b, q.a) for p, q in itertools.pairwise(rest)), space)
    except CoverageFailure:  # the new zone walls some passes off: the rest is what one can fly between
        rest, shut_m = _reachable(rest, space)
        ways = _routed(tuple((p.b, q.a) for p, q in itertools.pairwise(rest)), space)
    _, lost_now = _coverable(coverage.outline, space, coverage.area_id)
    newly = _newly_lost(coverage, done, space)
    lost = {**coverage.lost, **{k: v for k, v in lost_now.items() if k not in coverage.lost}}
    if shut_m > 0:
        lost[SHUT_IN] = lost.get(SHUT_IN, 0.0) + shut_m * coverage.spacing_m
    if not rest:
        return Remainder(None, sum(newly.values()), newly)
    left = Coverage(coverage.area_id, coverage.kind, tuple(rest), ways, coverage.spacing_m, coverage.trigger_m,
                    coverage.footprint_m, coverage.altitude_m, coverage.angle_deg, coverage.area_m2, lost,
                    coverage.outline)
    return Remainder(left, sum(newly.values()), newly)


def _newly_lost(coverage: Coverage, done: int, space: FreeSpace) -> dict[str, float]:
    """By new keep-out: its share of the area within the new margins, less what the old margins had
    already taken and what the passes flown photographed (overlapping new margins counted once)."""
    if not len(space.originals):
        return {}
    grow = space.clearance_m / math.cos(math.pi / (4 * ARC_SEGMENTS)) + 1e-6
    shapes = shapely.buffer(space.originals, grow, quad_segs=ARC_SEGMENTS)
    known = np.array([k.id in coverage.lost for k in space.keepouts])
    gone = shapely.union_all([shapely.union_all(shapes[known]), _footprints(coverage.passes[:done],
                                                                            coverage.footprint_m)])
    fresh = np.flatnonzero(~known & shapely.intersects(shapes, coverage.outline))
    taken = {space.keepouts[k].id: shapely.difference(shapely.intersection(shapes[k], coverage.outline), gone).area
             for k in fresh}
    taken = {k: v for k, v in taken.items() if v > 0}
    if not taken:
        return {}
    total = shapely.difference(shapely.intersection(shapely.union_all(shapes[fresh]), coverage.outline), gone).area
    scale = total / sum(taken.values())
    return {k: v * scale for k, v in taken.items()}


def _footprints(passes: Sequence[Pass], footprint: tuple[float, float]) -> shapely.Geometry:
    across, along = footprint
    if across <= 0 or not passes:
        return shapely.Polygon()
    return shapely.union_all([_swath(p.a, p.b, across, along) for p in passes])


# -- survey -----------------------------------------------------------------------------------------


def plan_survey(area: SurveyArea, space: FreeSpace, *, altitude_m: float) -> Coverage:
    altitude = area.flight_altitude(altitude_m)
    across, along = area.footprint_at(altitude)
    spacing = area.line_spacing(altitude)
    polygon = _polygon(area.polygon, area.holes)
    if not polygon.is_valid:  # the mission file's parser refuses these; a caller may not have used it
        raise CoverageFailure(f"survey {area.id}: not a simple polygon ({shapely.is_valid_reason(polygon)})")
    region, lost = _coverable(polygon, space, area.id)
    if region.is_empty:
        raise CoverageFailure(_all_lost(area.id, lost, polygon.area))
    angles = [area.angle_deg] if area.angle_deg is not None else _fewest_lines(region, spacing)
    best: tuple[tuple[int, float], Coverage] | None = None
    # Cheap first: the pass count and swept length of the likeliest bearings; routed ways for the best.
    scored = []
    for bearing in angles:
        lines = _sweep_segments(region, bearing, spacing)
        if lines:
            scored.append((len(lines), sum(math.dist(a, b) for a, b, _ in lines), bearing, lines))
    if not scored:
        raise CoverageFailure(f"survey {area.id}: no sweep line {spacing:.1f} m apart fits in what is left "
                              f"of the area ({region.area:.0f} m²)")
    scored.sort(key=lambda s: (s[0], s[1]))
    own_altitude = area.altitude_m is not None or (area.gsd_cm is not None and area.camera is not None)
    for count, _, bearing, lines in scored[:ROUTED_BEARINGS]:
        passes, ways, shut = _fly_cells(_cells(lines), space)
        coverage = Coverage(area.id, "survey", passes, ways, spacing, area.trigger_distance(altitude),
                            (across, along), altitude if own_altitude else None,
                            bearing, polygon.area, _with_shut_in(lost, shut, spacing), polygon)
        key = (count + sum(len(c) for c in shut) * len(lines), coverage.length_m)
        if best is None or key < best[0]:
            best = (key, coverage)
    assert best is not None
    return best[1]


def _polygon(shell: Sequence[Point], holes: Sequence[Sequence[Point]]) -> shapely.Polygon:
    return shapely.Polygon(shell, [list(h) for h in holes])


def _coverable(polygon: shapely.Polygon, space: FreeSpace, area_id: str) -> tuple[shapely.Geometry, dict[str, float]]:
    """The area minus every keep-out's margin (a circumscribed buffer: the lines keep the whole
    clearance, also at the corners), and the area each keep-out takes, by id."""
    if not len(space.originals):
        return polygon, {}
    # Polygon buffers lie inside the true round margin by up to (1 - cos(pi / 4n)) of it; grown so
    # that every point outside keeps the clearance.
    grow = space.clearance_m / math.cos(math.pi / (4 * ARC_SEGMENTS)) + 1e-6
    margins = shapely.buffer(space.originals, grow, quad_segs=ARC_SEGMENTS)
    touching = np.flatnonzero(shapely.intersects(margins, polygon))
    lost = {}
    for k in touching:
        taken = shapely.intersection(margins[k], polygon).area
        if taken > 0:
            lost[space.keepouts[k].id] = lost.get(space.keepouts[k].id, 0.0) + taken
    if not len(touching):
        return polygon, {}
    region = shapely.difference(polygon, shapely.union_all(margins[touching]))
    # Overlapping margins count once in the total (each keep-out is still named with its own share).
    overlap = sum(lost.values()) - (polygon.area - region.area)
    if overlap > 1e-9 and lost:
        scale = (polygon.area - region.area) / sum(lost.values())
        lost = {k: v * scale for k, v in lost.items()}
    return region, lost


def _all_lost(area_id: str, lost: dict[str, float], total: float) -> str:
    names = ", ".join(sorted(lost))
    return f"area {area_id}: all of it lies within the safety margin of {names} and cannot be covered" if names \
        else f"area {area_id}: nothing to cover"


def _fewest_lines(region: shapely.Geometry, spacing: float) -> list[float]:
    """The candidate bearings with the fewest sweep lines (the region's width across them, from its
    vertices alone), at most CLIPPED_BEARINGS of them: only those are clipped and counted."""
    bearings = np.asarray(_candidate_bearings(region))
    coords = shapely.get_coordinates(region)
    theta = np.radians(bearings)
    across = np.stack([np.cos(theta), -np.sin(theta)], axis=1)  # 90 degrees right of each bearing
    v = coords @ across.T
    lines = np.ceil((v.max(axis=0) - v.min(axis=0)) / spacing - 1e-9)
    order = np.lexsort((bearings, lines))
    return bearings[order[:CLIPPED_BEARINGS]].tolist()


def _candidate_bearings(region: shapely.Geometry) -> list[float]:
    """Every ANGLE_STEP_DEG, and the bearing of every edge of the region's outline (a sweep along
    the longest edge is most often the fewest turns)."""
    bearings = set(np.arange(0.0, 180.0, ANGLE_STEP_DEG).round(6).tolist())
    for poly in shapely.get_parts(region):
        ring = np.asarray(poly.exterior.coords)
        d = np.diff(ring, axis=0)
        long_enough = np.hypot(d[:, 0], d[:, 1]) > 1.0
        bearings.update((np.degrees(np.arctan2(d[long_enough, 0], d[long_enough, 1])) % 180.0).round(6).tolist())
    return sorted(bearings)


def _sweep_segments(region: shapely.Geometry, bearing_deg: float,
                    spacing: float) -> list[tuple[Point, Point, int]]:
    """The sweep lines along ``bearing_deg``, ``spacing`` apart (the outermost half a spacing in
    from the area's extent), clipped to ``region``: (start, end, line rank), each in the direction
    of the bearing, ranked across."""
    theta = math.radians(bearing_deg)
    along = np.array([math.sin(theta), math.cos(theta)])  # unit vector of the bearing (x east, y north)
    across = np.array([along[1], -along[0]])  # 90 degrees to the right
    coords = shapely.get_coordinates(region)
    v = coords @ across
    width = v.max() - v.min()
    count = max(1, math.ceil(width / spacing - 1e-9))
    # Centred: the first and last line the same way in from the extent.
    offsets = v.min() + (width - (count - 1) * spacing) / 2 + spacing * np.arange(count)
    return _scanlines(region, offsets, along, across)


def _rings(region: shapely.Geometry) -> np.ndarray:
    """Every edge of every ring of the region: (E, 2, 2)."""
    rings = shapely.get_rings(shapely.get_parts(region))
    coords, which = shapely.get_coordinates(rings, return_index=True)
    same = which[1:] == which[:-1]  # consecutive vertices of one ring (closed: last = first)
    return np.stack([coords[:-1][same], coords[1:][same]], axis=1)


def _scanlines(region: shapely.Geometry, offsets: np.ndarray, along: np.ndarray,
               across: np.ndarray) -> list[tuple[Point, Point, int]]:
    """The lines ``across · p = offset`` clipped to the region by the even-odd rule over all its ring
    edges at once (a scanline fill: exact, and far faster than one GEOS intersection per line)."""
    edges = _rings(region)
    u, v = edges @ along, edges @ across  # (E, 2) along / across each edge's two ends
    lo, hi = np.minimum(v[:, 0], v[:, 1]), np.maximum(v[:, 0], v[:, 1])
    # Half-open: an edge counts for a line that passes lo <= offset < hi (a vertex on the line once).
    hit = (lo[None, :] <= offsets[:, None]) & (offsets[:, None] < hi[None, :])
    line, edge = np.nonzero(hit)
    t = (offsets[line] - v[edge, 0]) / (v[edge, 1] - v[edge, 0])
    at = u[edge, 0] + t * (u[edge, 1] - u[edge, 0])
    order = np.lexsort((at, line))
    line, at = line[order], at[order]
    # Crossings come in pairs on each line: in, out, in, out.
    starts, ends, ranks = at[0::2], at[1::2], line[0::2]
    assert np.array_equal(ranks, line[1::2]), "an open ring"
    keep = ends - starts >= MIN_PASS_M
    out = []
    for a, b, k in zip(starts[keep], ends[keep], ranks[keep], strict=True):
        pa, pb = offsets[k] * across + a * along, offsets[k] * across + b * along
        out.append(((float(pa[0]), float(pa[1])), (float(pb[0]), float(pb[1])), int(k)))
    return out


def _cells(lines: list[tuple[Point, Point, int]]) -> list[list[tuple[Point, Point, int]]]:
    """Boustrophedon decomposition, line by line: a cell goes on to the next line while its last
    segment overlaps exactly one segment there and that one overlaps only it (holes and keep-outs
    split or merge cells)."""
    by_line: dict[int, list[tuple[Point, Point, int]]] = {}
    for seg in lines:
        by_line.setdefault(seg[2], []).append(seg)
    closed: list[list[tuple[Point, Point, int]]] = []
    open_cells: list[list[tuple[Point, Point, int]]] = []
    previous_rank = None
    for rank in sorted(by_line):
        segs = by_line[rank]
        if previous_rank is None or rank != previous_rank + 1:
            closed += open_cells
            open_cells = [[s] for s in segs]
            previous_rank = rank
            continue
        overlaps = [[j for j, s in enumerate(segs) if _overlap(cell[-1], s)] for cell in open_cells]
        taken_by = [sum(j in o for o in overlaps) for j in range(len(segs))]
        next_open = []
        used = set()
        for cell, o in zip(open_cells, overlaps, strict=True):
            if len(o) == 1 and taken_by[o[0]] == 1:
                cell.append(segs[o[0]])
                next_open.append(cell)
                used.add(o[0])
            else:
                closed.append(cell)
        next_open += [[s] for j, s in enumerate(segs) if j not in used]
        open_cells = next_open
        previous_rank = rank
    return closed + open_cells


def _overlap(s: tuple[Point, Point, int], t: tuple[Point, Point, int]) -> bool:
    """Do two segments of neighbouring lines overlap along the lines?"""
    d = np.subtract(s[1], s[0])
    n = math.hypot(*d)
    if n == 0:
        return False
    d = d / n
    s0, s1 = 0.0, n
    t0, t1 = sorted((float(np.dot(np.subtract(t[0], s[0]), d)), float(np.dot(np.subtract(t[1], s[0]), d))))
    return min(s1, t1) - max(s0, t0) > 0


def _variants(cell: list[tuple[Point, Point, int]]) -> list[list[tuple[Point, Point]]]:
    """A cell flown as a snake: from its first or its last line, first line forwards or back."""
    out = []
    for lines in (cell, cell[::-1]):
        for flip in (False, True):
            seq = []
            for k, (a, b, _) in enumerate(lines):
                forwards = (k % 2 == 0) != flip
                seq.append((a, b) if forwards else (b, a))
            out.append(seq)
    return out


def _fly_cells(cells: list[list[tuple[Point, Point, int]]], space: FreeSpace
               ) -> tuple[tuple[Pass, ...], tuple[tuple[Point, ...], ...], list[list[tuple[Point, Point, int]]]]:
    """The cells' snakes, in the order and from the ends of the shortest way; the ways routed; and
    the cells left out because keep-outs shut them off from the others (none, mostly)."""
    variants = [_variants(c) for c in cells]
    # Every variant enters and leaves at a corner of its cell: the ends of its first and last line.
    index: dict[Point, int] = {}
    for vs in variants:
        for v in vs:
            index.setdefault(v[0][0], len(index))
            index.setdefault(v[-1][1], len(index))
    graph = connect_stops(space, list(index)) if len(cells) > 1 else None
    entry = [[index[v[0][0]] for v in vs] for vs in variants]
    leave = [[index[v[-1][1]] for v in vs] for vs in variants]
    if graph is not None:
        # Cells the keep-outs shut off from the rest: only the part with the most line flown is flown.
        group = graph.component[[e[0] for e in entry]]
        swept = {g: sum(math.dist(a, b) for c, gc in zip(cells, group, strict=True) if gc == g for a, b, _ in c)
                 for g in set(group.tolist())}
        keep = group == max(swept, key=lambda g: (swept[g], -g))
        if not keep.all():
            shut = [c for c, k in zip(cells, keep, strict=True) if not k]
            kept = [k for k in range(len(cells)) if keep[k]]
            passes, ways, _ = _fly_cells([cells[k] for k in kept], space)
            return passes, ways, shut

    if graph is not None:
        # cost[i * 4 + v, j * 4 + w]: from leaving cell i (variant v) to entering cell j (variant w)
        cost = graph.distance[np.ix_(np.ravel(leave), np.ravel(entry))].copy()
        for c in range(len(cells)):
            cost[c * 4:c * 4 + 4, c * 4:c * 4 + 4] = np.inf
        order = _order_cells(cost)
    else:
        order = [(0, 0)]
    passes: list[Pass] = []
    ways: list[tuple[Point, ...]] = []
    for step, (ci, vi) in enumerate(order):
        cell_lines = cells[ci] if vi < 2 else cells[ci][::-1]
        for k, (a, b) in enumerate(variants[ci][vi]):
            if passes:
                if k == 0:
                    assert graph is not None
                    pi, pv = order[step - 1]
                    ways.append(tuple(graph.path(leave[pi][pv], entry[ci][vi])))
                else:
                    ways.append((passes[-1].b, a))
            passes.append(Pass(a, b, ci, cell_lines[k][2]))
    return tuple(passes), _routed(tuple(ways), space), []


SHUT_IN = "shut in by keep-outs"  # the key in ``lost`` of what keep-outs wall off from the rest


def _with_shut_in(lost: dict[str, float], shut: list[list[tuple[Point, Point, int]]],
                  spacing: float) -> dict[str, float]:
    """``lost`` and the lines left out (their length times the spacing: the strip they would cover)."""
    if not shut:
        return lost
    return {**lost, SHUT_IN: sum(math.dist(a, b) for c in shut for a, b, _ in c) * spacing}


def _order_cells(cost: np.ndarray) -> list[tuple[int, int]]:
    """(cell, variant) in flying order: the shortest way through every cell once."""
    n = len(cost) // 4
    return _exact_order(cost) if n <= EXACT_CELLS else _greedy_order(cost)


def _exact_order(cost: np.ndarray) -> list[tuple[int, int]]:
    """Held-Karp over (set of cells, last cell, its variant)."""
    n = len(cost) // 4
    full = 1 << n
    best = np.full((full, n * 4), np.inf)
    back = np.full((full, n * 4), -1, dtype=np.int64)
    for c in range(n):
        best[1 << c, c * 4:c * 4 + 4] = 0.0
    for mask in range(1, full):
        row = best[mask]
        if not np.isfinite(row).any():
            continue
        via = row[:, None] + cost  # (from state, to state)
        k = via.argmin(axis=0)
        v = via[k, np.arange(n * 4)]
        for c in range(n):
            if mask & (1 << c):
                continue
            cols = slice(c * 4, c * 4 + 4)
            nxt = mask | (1 << c)
            better = v[cols] < best[nxt, cols]
            best[nxt, cols] = np.where(better, v[cols], best[nxt, cols])
            back[nxt, cols] = np.where(better, k[cols], back[nxt, cols])
    state = int(best[full - 1].argmin())
    mask = full - 1
    order = []
    while state >= 0:
        order.append((state // 4, state % 4))
        prev = int(back[mask, state])
        mask &= ~(1 << (state // 4))
        state = prev
    return order[::-1]


def _greedy_order(cost: np.ndarray) -> list[tuple[int, int]]:
    """Nearest next cell, from every first (cell, variant) at once; the shortest of those, its
    variants then chosen best for that order of cells (:func:`_best_variants`)."""
    n4 = len(cost)
    n = n4 // 4
    at = np.arange(n4)
    left = np.ones((n4, n), dtype=bool)
    left[at, at // 4] = False
    total = np.zeros(n4)
    orders = [at]
    finite = np.where(np.isfinite(cost), cost, 1e18)
    for _ in range(n - 1):
        row = np.where(np.repeat(left, 4, axis=1), finite[at], np.inf)
        nxt = row.argmin(axis=1)
        total += row[np.arange(n4), nxt]
        left[np.arange(n4), nxt // 4] = False
        at = nxt
        orders.append(at)
    best = np.stack(orders, axis=1)[int(total.argmin())]
    return _best_variants([int(k) // 4 for k in best], cost)


def _best_variants(cells: list[int], cost: np.ndarray) -> list[tuple[int, int]]:
    """For cells flown in this order, the variant of each that makes the shortest way (Viterbi)."""
    best = np.zeros(4)
    back = []
    for a, b in itertools.pairwise(cells):
        via = best[:, None] + cost[a * 4:a * 4 + 4, b * 4:b * 4 + 4]
        back.append(via.argmin(axis=0))
        best = via.min(axis=0)
    v = int(best.argmin())
    variants = [v]
    for step in reversed(back):
        v = int(step[v])
        variants.append(v)
    return list(zip(cells, variants[::-1], strict=True))


def _routed(ways: tuple[tuple[Point, ...], ...], space: FreeSpace) -> tuple[tuple[Point, ...], ...]:
    """Straight turns that come too close to a keep-out (a concave margin), routed round it."""
    straight = [k for k, w in enumerate(ways) if len(w) == 2]
    if not straight:
        return ways
    segments = np.array([ways[k] for k in straight], dtype=np.float64)
    blocked = space.blocked(segments)
    if not blocked.any():
        return ways
    out = list(ways)
    turns = np.asarray(straight)[blocked]
    graph = connect_stops(space, [p for k in turns for p in ways[k]])  # all of them in one graph
    for n, k in enumerate(turns):
        if not math.isfinite(graph.distance[2 * n, 2 * n + 1]):  # the callers keep one reachable part only
            raise CoverageFailure(f"no way round the keep-outs from {ways[k][0]} to {ways[k][-1]}")
        out[k] = tuple(graph.path(2 * n, 2 * n + 1))
    return tuple(out)


# -- search -----------------------------------------------------------------------------------------


def plan_search(area: SearchArea, space: FreeSpace, *, altitude_m: float) -> Coverage:
    altitude = area.altitude_m if area.altitude_m is not None else altitude_m
    if area.pattern == "parallel":
        square = _square_about(area.datum, area.extent_m, area.bearing_deg)
        survey = SurveyArea(id=area.id, polygon=square, spacing_m=area.spacing_m, angle_deg=area.bearing_deg,
                            altitude_m=altitude, priority=area.priority)
        coverage = plan_survey(survey, space, altitude_m=altitude)
        return Coverage(area.id, "search", coverage.passes, coverage.ways, area.spacing_m, 0.0, (0.0, 0.0),
                        area.altitude_m, area.bearing_deg, coverage.area_m2, coverage.lost, coverage.outline)
    legs = search_legs(area)
    passes, ways, shut_m = _clipped_legs(legs, space, area.id)
    region = shapely.Polygon(_pattern_outline(legs))
    _, lost = _coverable(region, space, area.id)
    if shut_m > 0:
        lost = {**lost, SHUT_IN: shut_m * area.spacing_m}
    return Coverage(area.id, "search", passes, ways, area.spacing_m, 0.0, (0.0, 0.0), area.altitude_m,
                    area.bearing_deg, region.area, lost, region)


def search_legs(area: SearchArea) -> list[Point]:
    """The pattern's turning points from the datum (IAMSAR Vol. II ch. 5): each leg one polyline step."""
    d = np.asarray(area.datum, dtype=float)
    if area.pattern == "expanding_square":
        # Legs of 1, 1, 2, 2, 3, 3, ... track spacings, turning right, until the square reaches the extent.
        points, p, bearing, k = [d.copy()], d.copy(), area.bearing_deg, 1
        while True:
            for _ in range(2):
                p = p + _unit(bearing) * k * area.spacing_m
                points.append(p.copy())
                bearing += 90.0
            if k * area.spacing_m / 2 >= area.extent_m:
                break
            k += 1
        return [(float(q[0]), float(q[1])) for q in points]
    if area.pattern == "sector":
        # Three equilateral triangles of side R, each with an apex at the datum, 60 degrees apart: out,
        # across, back through the datum and on (the next one's out leg), six spokes in all.
        r, b = area.extent_m, area.bearing_deg
        turns = [b, b + 60, None, b + 240, b + 300, None, b + 120, b + 180, None]
        return [(float(q[0]), float(q[1])) for q in
                [d] + [d if t is None else d + _unit(t) * r for t in turns]]
    raise ValueError(f"no turning points for pattern {area.pattern!r}")


def _pattern_outline(points: list[Point]) -> list[Point]:
    hull = shapely.MultiPoint(points).convex_hull
    return list(hull.exterior.coords)[:-1] if hull.geom_type == "Polygon" else list(points)


def _margins(space: FreeSpace) -> shapely.Geometry:
    """Every keep-out's margin as one shape, circumscribed (a point outside keeps the clearance)."""
    if not len(space.originals):
        return shapely.Polygon()
    grow = space.clearance_m / math.cos(math.pi / (4 * ARC_SEGMENTS)) + 1e-6
    return shapely.union_all(shapely.buffer(space.originals, grow, quad_segs=ARC_SEGMENTS))


def _cut(polyline: Sequence[Point], margins: shapely.Geometry, rank: int) -> list[Pass]:
    """The polyline's legs as passes, each cut where it crosses a margin, in flying order."""
    passes: list[Pass] = []
    for a, b in itertools.pairwise(polyline):
        if math.dist(a, b) < MIN_PASS_M:
            continue
        line = shapely.LineString([a, b])
        left = shapely.difference(line, margins) if not margins.is_empty else line
        parts = [p for p in shapely.get_parts(left) if p.geom_type == "LineString" and p.length >= MIN_PASS_M]
        pieces = []
        for p in parts:
            c = p.coords
            s, e = (c[0], c[-1]) if math.dist(a, c[0]) <= math.dist(a, c[-1]) else (c[-1], c[0])
            pieces.append(((float(s[0]), float(s[1])), (float(e[0]), float(e[1]))))
        pieces.sort(key=lambda q: math.dist(a, q[0]))
        passes += [Pass(s, e, 0, rank) for s, e in pieces]
    return passes


def _clipped_legs(legs: list[Point], space: FreeSpace,
                  area_id: str) -> tuple[tuple[Pass, ...], tuple[tuple[Point, ...], ...], float]:
    """The pattern's legs as passes, each cut where it crosses a keep-out's margin; the gaps, and
    the turns, routed round the keep-outs; and the length of the legs walled off (left out)."""
    passes = [Pass(p.a, p.b, 0, k) for k, p in enumerate(_cut(legs, _margins(space), 0))]
    if not passes:
        raise CoverageFailure(f"search {area_id}: every leg lies within a keep-out's safety margin")
    passes, shut_m = _reachable(passes, space)
    ways = tuple((p.b, q.a) for p, q in itertools.pairwise(passes))
    return tuple(passes), _routed(ways, space), shut_m


def _reachable(passes: list[Pass], space: FreeSpace) -> tuple[list[Pass], float]:
    """The passes one can fly between (the part with the most length, when keep-outs wall some off
    from the others), in their order, and the length left out."""
    if len(passes) < 2 or space.tree is None:
        return passes, 0.0
    graph = connect_stops(space, [q for p in passes for q in (p.a, p.b)])
    group = graph.component[::2]
    length: dict[int, float] = {}
    for p, g in zip(passes, group.tolist(), strict=True):
        length[g] = length.get(g, 0.0) + p.length_m
    best = max(length, key=lambda g: (length[g], -g))
    kept = [p for p, g in zip(passes, group.tolist(), strict=True) if g == best]
    return kept, sum(length.values()) - length[best]


def _square_about(centre: Point, half: float, bearing: float) -> tuple[Point, ...]:
    c = np.asarray(centre, dtype=float)
    u, v = _unit(bearing), _unit(bearing + 90.0)
    return tuple((float(p[0]), float(p[1])) for p in
                 (c - u * half - v * half, c + u * half - v * half, c + u * half + v * half, c - u * half + v * half))


def _unit(bearing_deg: float) -> np.ndarray:
    t = math.radians(bearing_deg)
    return np.array([math.sin(t), math.cos(t)])


# -- corridor ---------------------------------------------------------------------------------------


def plan_corridor(area: CorridorArea, space: FreeSpace, *, altitude_m: float) -> Coverage:
    """Lines along the polyline, ``spacing`` apart across the width, flown back and forth."""
    altitude = area.flight_altitude(altitude_m)
    spacing = area.line_spacing(altitude)
    count = max(1, math.ceil(area.width_m / spacing - 1e-9))
    offsets = (np.arange(count) - (count - 1) / 2) * (area.width_m / count if count > 1 else 0.0)
    centre = shapely.LineString(area.line)
    legs: list[list[Point]] = []
    for k, off in enumerate(offsets):
        line = centre.offset_curve(float(off), join_style="mitre", mitre_limit=4.0) if off else centre
        # A tight bend can break an offset line in pieces (a MultiLineString): flown one after the other.
        pieces = [[(float(x), float(y)) for x, y in part.coords] for part in shapely.get_parts(line)
                  if part.length >= MIN_PASS_M]
        pts = [q for piece in pieces for q in piece]
        legs.append(pts if k % 2 == 0 else pts[::-1])
    margins = _margins(space)
    passes = [p for k, leg in enumerate(legs) for p in _cut(leg, margins, k)]
    if not passes:
        raise CoverageFailure(f"corridor {area.id}: all of it lies within a keep-out's safety margin")
    passes, shut_m = _reachable(passes, space)
    ways = tuple((p.b, q.a) for p, q in itertools.pairwise(passes))
    outline = centre.buffer(area.width_m / 2, cap_style="flat", join_style="mitre")
    _, lost = _coverable(outline, space, area.id)
    if shut_m > 0:
        lost = {**lost, SHUT_IN: shut_m * spacing}
    across, along = area.footprint_at(altitude)
    return Coverage(area.id, "corridor", tuple(passes), _routed(ways, space), spacing,
                    area.trigger_distance(altitude), (across, along), area.altitude_m,
                    _bearing(area.line[0], area.line[1]), outline.area, lost, outline)


def _bearing(a: Point, b: Point) -> float:
    return math.degrees(math.atan2(b[0] - a[0], b[1] - a[1])) % 360.0


# -- helpers ----------------------------------------------------------------------------------------


def _polyline_m(points: Sequence[Point]) -> float:
    return sum(math.dist(a, b) for a, b in itertools.pairwise(points))


def _swath(a: Point, b: Point, across: float, along: float) -> shapely.Polygon:
    """The ground seen along a pass: ``across`` wide, reaching half a footprint past either end."""
    d = np.subtract(b, a)
    n = math.hypot(*d)
    u = d / n if n > 0 else np.array([0.0, 1.0])
    v = np.array([-u[1], u[0]])
    p0, p1 = np.asarray(a) - u * along / 2, np.asarray(b) + u * along / 2
    return shapely.Polygon([p0 - v * across / 2, p1 - v * across / 2, p1 + v * across / 2, p0 + v * across / 2])
