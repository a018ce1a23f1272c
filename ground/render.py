"""PNG pictures of plans: the map (keep-outs, margins, route, numbered stops, flown track) and
the goal tree. matplotlib with the Agg backend: no screen needed."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import shapely

from umca.modules.decision import GoalNode, GoalTree, NodeState
from umca.modules.mission import MissionSpec, Point
from umca.modules.routing import Route


def _fill(ax, polygon, **kw) -> None:
    xs, ys = zip(*[*list(polygon), polygon[0]], strict=True)
    ax.fill(xs, ys, **kw)


def _outline(ax, geom, **kw) -> None:
    parts = geom.geoms if hasattr(geom, "geoms") else [geom]
    for part in parts:
        xs, ys = part.exterior.xy
        ax.plot(xs, ys, **kw)


def render_map(path: Path, spec: MissionSpec, route: Route | None = None, *,
               earlier_routes: Sequence[Route] = (), track: Sequence[Point] = (),
               title: str | None = None, extra_zones: Sequence[tuple[str, Sequence[Point]]] = ()) -> None:
    """Draw the mission: obstacles, zones with their margins, the route and the numbered stops."""
    fig, ax = plt.subplots(figsize=(9, 8), dpi=110)
    blocking = {o.id for o in spec.blocking_obstacles()}
    margin = spec.safety_margin_m
    for o in spec.obstacles:
        tall = o.id in blocking
        _fill(ax, o.polygon, color="dimgray" if tall else "silver", alpha=0.85 if tall else 0.5)
        cx, cy = shapely.Polygon(o.polygon).centroid.coords[0]
        label = o.id + ("" if o.height_m is None else f"\n{o.height_m:g} m")
        ax.text(cx, cy, label, ha="center", va="center", fontsize=7, color="white" if tall else "black")
        if tall and margin > 0:
            _outline(ax, shapely.Polygon(o.polygon).buffer(margin), color="dimgray", lw=0.8, ls="--")
    zones = [(z.id, z.polygon) for z in spec.no_fly_zones] + list(extra_zones)
    for zid, polygon in zones:
        _fill(ax, polygon, color="red", alpha=0.3)
        cx, cy = shapely.Polygon(polygon).centroid.coords[0]
        ax.text(cx, cy, zid, ha="center", va="center", fontsize=8, color="darkred")
        if margin > 0:
            _outline(ax, shapely.Polygon(polygon).buffer(margin), color="red", lw=0.8, ls="--")
    for k, old in enumerate(earlier_routes):
        pts = [p for leg in old.legs for p in leg.path]
        if pts:
            xs, ys = zip(*pts, strict=True)
            ax.plot(xs, ys, color="tab:orange", lw=1.2, ls=":", label="earlier plan" if k == 0 else None)
    if route is not None:
        pts = [route.start] + [p for leg in route.legs for p in leg.path[1:]]
        xs, ys = zip(*pts, strict=True)
        ax.plot(xs, ys, color="tab:blue", lw=1.8, label=f"route {route.length_m:.0f} m")
    if track:
        xs, ys = zip(*track, strict=True)
        ax.plot(xs, ys, color="tab:green", lw=1.0, alpha=0.9, label="flown track")
    positions = {w.id: w.at for w in spec.waypoints} | {t.id: t.at for t in spec.targets}
    order = list(route.order) if route is not None else list(positions)
    for w in spec.waypoints:
        ax.plot(*w.at, marker="o", color="tab:blue", ms=6)
    for t in spec.targets:
        ax.plot(*t.at, marker="*", color="tab:purple", ms=11)
    for n, sid in enumerate(order, start=1):
        if sid in positions:
            x, y = positions[sid]
            ax.annotate(f"{n}:{sid}", (x, y), textcoords="offset points", xytext=(5, 5), fontsize=8)
    ax.plot(*spec.home, marker="s", color="black", ms=8, label="home")
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or spec.name)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def render_tree(path: Path, tree: GoalTree) -> None:
    """Draw the goal tree top-down: leaves (atomic tasks) orange, achieved green, failed red."""
    positions: dict[int, tuple[float, float]] = {}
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
        positions[ident] = (x, -depth)
        return x

    layout(tree.root, 0, None)
    width = max(6.0, next_x[0] * 1.25)
    fig, ax = plt.subplots(figsize=(min(width, 40), 1.8 * tree.levels + 1), dpi=100)
    for ident, node, parent in nodes:
        x, y = positions[ident]
        if parent is not None:
            px, py = positions[parent]
            ax.plot([px, x], [py, y], color="gray", lw=0.8, zorder=1)
        if node.state is NodeState.FAILED:
            colour = "salmon"
        elif not node.children:
            colour = "orange"
        else:
            colour = "palegreen"
        label = node.goal.replace("_", " ") + (f"\n{node.subject}" if node.subject else "")
        if node.task:
            label += f"\n[{node.task}]"
        ax.text(x, y, label, ha="center", va="center", fontsize=6.5, zorder=2,
                bbox={"boxstyle": "round", "fc": colour, "ec": "gray"})
    ax.set_xlim(-1, next_x[0])
    ax.set_ylim(-tree.levels + 0.4, 0.6)
    ax.axis("off")
    status = "achieved" if tree.ok else "FAILED: " + "; ".join(tree.failures())[:120]
    ax.set_title(f"goal tree: {tree.size} nodes, {tree.levels} levels, {status}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
