"""PNG pictures of plans: the map (keep-outs, margins, route, numbered stops, flown track) and
the goal tree.

Drawn with Pillow, not matplotlib: `umca plan` draws both pictures in a cold process, and loading
matplotlib alone took longer (~0.35 s here) than the whole command may (issue 21: 0.40 s with the
pictures, `benchmarks/cli_bench.py`). Pillow loads in ~20 ms and draws these in a few ms. The
campaign's figures (charts, `experiments/figures.py`) stay with matplotlib.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Mapping, Sequence
from functools import cache
from pathlib import Path

import shapely
from PIL import Image, ImageDraw, ImageFont

from umca.modules.coverage import Coverage
from umca.modules.decision import GoalNode, GoalTree, NodeState
from umca.modules.mission import MissionSpec, Point
from umca.modules.routing import Route

Colour = tuple[int, int, int] | tuple[int, int, int, int]
MAP_SIZE = (990, 880)  # pixels, as the 9 x 8 in at 110 dpi of the matplotlib pictures before
PLOT_BOX = (70, 40, 970, 820)  # left, top, right, bottom of the plotting area
DIMGRAY, SILVER, RED, DARKRED = (105, 105, 105), (192, 192, 192), (220, 30, 30), (139, 0, 0)
BLUE, ORANGE, GREEN, PURPLE = (31, 119, 180), (255, 127, 14), (44, 160, 44), (148, 103, 189)
GRID, INK = (225, 225, 225), (0, 0, 0)
TEAL, OLIVE = (23, 190, 207), (120, 140, 30)


@cache
def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    return ImageFont.load_default(size=size)


class _Frame:
    """Local metres (east, north) to pixels, one scale for both axes (north up)."""

    def __init__(self, points: Iterable[Point], box: tuple[int, int, int, int] = PLOT_BOX) -> None:
        xs, ys = zip(*points, strict=True)
        x0, x1, y0, y1 = min(xs), max(xs), min(ys), max(ys)
        pad = 0.05 * max(x1 - x0, y1 - y0, 20.0)
        self.x0, self.x1, self.y0, self.y1 = x0 - pad, x1 + pad, y0 - pad, y1 + pad
        left, top, right, bottom = box
        self.scale = min((right - left) / (self.x1 - self.x0), (bottom - top) / (self.y1 - self.y0))
        # Centre the map in the box; widen the visible range to the box (equal aspect).
        self.left = left + ((right - left) - self.scale * (self.x1 - self.x0)) / 2
        self.top = top + ((bottom - top) - self.scale * (self.y1 - self.y0)) / 2
        self.box = box

    def __call__(self, p: Sequence[float]) -> tuple[float, float]:
        return (self.left + (p[0] - self.x0) * self.scale, self.top + (self.y1 - p[1]) * self.scale)

    def many(self, points: Iterable[Sequence[float]]) -> list[tuple[float, float]]:
        return [self(p) for p in points]

    def metres_at(self, px: float, py: float) -> tuple[float, float]:
        return (self.x0 + (px - self.left) / self.scale, self.y1 - (py - self.top) / self.scale)


def _nice_step(span: float, ticks: int = 8) -> float:
    raw = span / ticks
    magnitude = 10 ** math.floor(math.log10(raw))
    return next(m * magnitude for m in (1, 2, 5, 10) if m * magnitude >= raw)


def _grid(draw: ImageDraw.ImageDraw, frame: _Frame) -> None:
    left, top, right, bottom = frame.box
    (xa, ya), (xb, yb) = frame.metres_at(left, bottom), frame.metres_at(right, top)
    step = _nice_step(max(xb - xa, yb - ya))
    font = _font(11)
    x = math.ceil(xa / step) * step
    while x <= xb:
        px = frame((x, 0))[0]
        draw.line([(px, top), (px, bottom)], fill=GRID)
        draw.text((px, bottom + 4), f"{x:g}", fill=INK, font=font, anchor="mt")
        x += step
    y = math.ceil(ya / step) * step
    while y <= yb:
        py = frame((0, y))[1]
        draw.line([(left, py), (right, py)], fill=GRID)
        draw.text((left - 4, py), f"{y:g}", fill=INK, font=font, anchor="rm")
        y += step
    draw.rectangle(frame.box, outline=INK)
    draw.text(((left + right) / 2, bottom + 22), "east (m)", fill=INK, font=font, anchor="mt")
    draw.text((12, (top + bottom) / 2), "north (m)", fill=INK, font=font, anchor="lm")


def _dashed(draw: ImageDraw.ImageDraw, points: Sequence[tuple[float, float]], colour: Colour, *,
            dash: float = 6.0, gap: float = 4.0, width: int = 1) -> None:
    """A dashed polyline (Pillow draws solid lines only)."""
    on, left = True, dash
    for (x0, y0), (x1, y1) in itertools.pairwise(points):
        length = math.hypot(x1 - x0, y1 - y0)
        at = 0.0
        while at < length:
            run = min(left, length - at)
            if on:
                a, b = at / length, (at + run) / length
                draw.line([(x0 + (x1 - x0) * a, y0 + (y1 - y0) * a), (x0 + (x1 - x0) * b, y0 + (y1 - y0) * b)],
                          fill=colour, width=width)
            at += run
            left -= run
            if left <= 1e-9:
                on = not on
                left = dash if on else gap


def _outlines(geom: shapely.Geometry) -> list[list[tuple[float, float]]]:
    parts = geom.geoms if hasattr(geom, "geoms") else [geom]
    return [list(part.exterior.coords) for part in parts if not part.is_empty]


def _star(x: float, y: float, r: float) -> list[tuple[float, float]]:
    return [(x + (r if k % 2 == 0 else r * 0.45) * math.sin(k * math.pi / 5),
             y - (r if k % 2 == 0 else r * 0.45) * math.cos(k * math.pi / 5)) for k in range(10)]


def render_map(path: Path, spec: MissionSpec, route: Route | None = None, *,
               earlier_routes: Sequence[Route] = (), track: Sequence[Point] = (),
               title: str | None = None, extra_zones: Sequence[tuple[str, Sequence[Point]]] = (),
               coverages: Mapping[str, Coverage] | None = None,
               photos: Sequence[Sequence[Point]] = ()) -> None:
    """Draw the mission: obstacles, zones with their margins, the areas (with their holes), the
    route and the numbered stops; ``coverages``: the areas' passes and the ways between them as
    planned; ``photos``: ground footprints of photos taken (a trace's), else the passes' swaths."""
    coverages = coverages or {}
    blocking = {o.id for o in spec.blocking_obstacles()}
    margin = spec.safety_margin_m
    zones = [(z.id, z.polygon) for z in spec.no_fly_zones] + list(extra_zones)
    margins = [(shapely.Polygon(o.polygon).buffer(margin), DIMGRAY) for o in spec.obstacles if o.id in blocking]
    margins += [(shapely.Polygon(p).buffer(margin), RED) for _, p in zones]
    margins = [(g, c) for g, c in margins if margin > 0]
    routes_pts = [[p for leg in r.legs for p in leg.path] for r in earlier_routes]
    route_pts = [route.start] + [p for leg in route.legs for p in leg.path[1:]] if route is not None else []
    positions = {w.id: w.at for w in spec.waypoints} | {t.id: t.at for t in spec.targets}
    extent = [spec.home, *positions.values(), *route_pts, *track, *(p for r in routes_pts for p in r)]
    extent += [p for o in spec.obstacles for p in o.polygon] + [p for _, poly in zones for p in poly]
    extent += [p for g, _ in margins for ring in _outlines(g) for p in ring]
    area_shapes = [(a.id, c.outline) for a in spec.areas if (c := coverages.get(a.id)) is not None]
    extent += [p for _, g in area_shapes for ring in _outlines(g) for p in ring]
    extent += [p for c in coverages.values() for p in c.path()] + [p for f in photos for p in f]
    frame = _Frame(extent)

    image = Image.new("RGB", MAP_SIZE, "white")
    draw = ImageDraw.Draw(image)
    _grid(draw, frame)
    # Translucent fills on a layer of their own, composited once.
    layer = Image.new("RGBA", MAP_SIZE, (0, 0, 0, 0))
    fills = ImageDraw.Draw(layer)
    for o in spec.obstacles:
        tall = o.id in blocking
        fills.polygon(frame.many(o.polygon), fill=(*(DIMGRAY if tall else SILVER), 217 if tall else 128))
    swaths = [list(f) for f in photos] or [ring for c in coverages.values() for ring in _outlines(c.footprints())]
    for footprint in swaths:  # under the zones: a zone over photographed ground stays visible
        fills.polygon(frame.many(footprint), fill=(*OLIVE, 40))
    image.paste(layer, (0, 0), layer)
    layer = Image.new("RGBA", MAP_SIZE, (0, 0, 0, 0))
    fills = ImageDraw.Draw(layer)
    for _, polygon in zones:
        fills.polygon(frame.many(polygon), fill=(*RED, 77))
    image.paste(layer, (0, 0), layer)
    draw = ImageDraw.Draw(image)
    small, label_font = _font(10), _font(11)
    for o in spec.obstacles:
        tall = o.id in blocking
        cx, cy = frame(shapely.Polygon(o.polygon).centroid.coords[0])
        label = o.id + ("" if o.height_m is None else f"\n{o.height_m:g} m")
        draw.multiline_text((cx, cy), label, fill="white" if tall else INK, font=small, anchor="mm", align="center")
    for zid, polygon in zones:
        draw.text(frame(shapely.Polygon(polygon).centroid.coords[0]), zid, fill=DARKRED, font=label_font, anchor="mm")
    for geom, colour in margins:
        for ring in _outlines(geom):
            _dashed(draw, frame.many(ring), colour)
    for area_id, outline in area_shapes:
        for part in outline.geoms if hasattr(outline, "geoms") else [outline]:
            for ring in [part.exterior, *part.interiors]:
                draw.line(frame.many(list(ring.coords)), fill=OLIVE, width=2)
        draw.text(frame(outline.representative_point().coords[0]), area_id, fill=OLIVE, font=label_font, anchor="mm")
    legend: list[tuple[str, Colour]] = []
    for k, pts in enumerate(routes_pts):
        if len(pts) > 1:
            _dashed(draw, frame.many(pts), ORANGE, dash=2.0, gap=3.0, width=2)
            if k == 0:
                legend.append(("earlier plan", ORANGE))
    if len(route_pts) > 1 and route is not None:
        draw.line(frame.many(_with_areas(route, coverages)), fill=BLUE, width=3, joint="curve")
        legend.append((f"route {route.length_m:.0f} m", BLUE))
    for c in coverages.values():
        for p in c.passes:
            draw.line(frame.many([p.a, p.b]), fill=TEAL, width=3)
    if coverages:
        legend.append(("passes (camera on)", TEAL))
    if swaths:
        legend.append(("photo footprints" if photos else "passes' swaths", OLIVE))
    if len(track) > 1:
        draw.line(frame.many(track), fill=GREEN, width=1)
        legend.append(("flown track", GREEN))
    for w in spec.waypoints:
        x, y = frame(w.at)
        draw.ellipse((x - 4, y - 4, x + 4, y + 4), fill=BLUE)
    for t in spec.targets:
        draw.polygon(_star(*frame(t.at), 8), fill=PURPLE)
    order = list(route.order) if route is not None else list(positions)
    for n, sid in enumerate(order, start=1):
        if sid in positions:
            x, y = frame(positions[sid])
            draw.text((x + 7, y - 7), f"{n}:{sid}", fill=INK, font=label_font, anchor="ld")
    hx, hy = frame(spec.home)
    draw.rectangle((hx - 5, hy - 5, hx + 5, hy + 5), fill=INK)
    legend.append(("home", INK))
    _legend(draw, legend)
    draw.text((MAP_SIZE[0] / 2, 20), title or spec.name, fill=INK, font=_font(14), anchor="mm")
    image.save(path, format="PNG", compress_level=3)


def _with_areas(route: Route, coverages: Mapping[str, Coverage]) -> list[Point]:
    """The route's points with each area's passes and ways between its entry and its exit."""
    points = [route.start]
    for leg in route.legs:
        points += list(leg.path[1:])
        if leg.to in coverages:
            points += coverages[leg.to].path()
    return points


def _legend(draw: ImageDraw.ImageDraw, entries: Sequence[tuple[str, Colour]]) -> None:
    font = _font(11)
    width = 40 + max(draw.textlength(text, font=font) for text, _ in entries)
    right, top = PLOT_BOX[2] - 8, PLOT_BOX[1] + 8
    left = right - width
    draw.rectangle((left, top, right, top + 8 + 18 * len(entries)), fill="white", outline=GRID)
    for k, (text, colour) in enumerate(entries):
        y = top + 13 + 18 * k
        draw.line([(left + 6, y), (left + 28, y)], fill=colour, width=3)
        draw.text((left + 34, y), text, fill=INK, font=font, anchor="lm")


def render_tree(path: Path, tree: GoalTree) -> None:
    """Draw the goal tree top-down: leaves (atomic tasks) orange, achieved green, failed red."""
    positions: dict[int, tuple[float, int]] = {}
    nodes: list[tuple[int, GoalNode, int | None]] = []
    next_x = [0.0]

    def layout(node: GoalNode, depth: int, parent: int | None) -> float:
        ident = len(nodes)
        nodes.append((ident, node, parent))
        if node.children:
            xs = [layout(c, depth + 1, ident) for c in node.children]
            x = sum(xs) / len(xs)
        else:
            x = next_x[0]
            next_x[0] += 1.0
        positions[ident] = (x, depth)
        return x

    layout(tree.root, 0, None)
    column, row = 96, 120  # pixels per leaf and per level
    width = min(max(600, int(next_x[0] * column) + 40), 6000)
    column = (width - 40) / max(next_x[0], 1.0)
    image = Image.new("RGB", (width, row * tree.levels + 60), "white")
    draw = ImageDraw.Draw(image)
    font = _font(10)

    def at(ident: int) -> tuple[float, float]:
        x, depth = positions[ident]
        return (20 + (x + 0.5) * column, 70 + depth * row)

    for ident, _node, parent in nodes:
        if parent is not None:
            draw.line([at(parent), at(ident)], fill=(128, 128, 128), width=1)
    for ident, node, _parent in nodes:
        if node.state is NodeState.FAILED:
            colour: Colour = (250, 128, 114)
        elif not node.children:
            colour = (255, 165, 0)
        else:
            colour = (152, 251, 152)
        label = node.goal.replace("_", " ") + (f"\n{node.subject}" if node.subject else "")
        if node.task:
            label += f"\n[{node.task}]"
        x, y = at(ident)
        left, top, right, bottom = draw.multiline_textbbox((x, y), label, font=font, anchor="mm", align="center")
        draw.rounded_rectangle((left - 5, top - 4, right + 5, bottom + 4), radius=6, fill=colour,
                               outline=(128, 128, 128))
        draw.multiline_text((x, y), label, fill=INK, font=font, anchor="mm", align="center")
    status = "achieved" if tree.ok else "FAILED: " + "; ".join(tree.failures())[:120]
    draw.text((width / 2, 18), f"goal tree: {tree.size} nodes, {tree.levels} levels, {status}", fill=INK,
              font=_font(12), anchor="mm")
    image.save(path, format="PNG", compress_level=3)
