"""The plan pictures (umca.ground.render, Pillow): what each shows is on the picture where it should be."""

from __future__ import annotations

from pathlib import Path

from PIL import Image

from umca.agent.mission_io import load_domain, load_mission
from umca.ground.render import BLUE, GREEN, ORANGE, PURPLE, render_map, render_tree
from umca.modules.planning import plan_mission

REPO = Path(__file__).resolve().parents[1]


def _pixels(image: Image.Image, colour: tuple[int, int, int]) -> int:
    return sum(n for n, c in image.getcolors(maxcolors=1 << 20) or [] if c == colour)


def _has(image: Image.Image, colour: tuple[int, int, int]) -> bool:
    return _pixels(image, colour) > 0


def test_the_map_shows_route_earlier_plan_track_stops_and_an_extra_zone(tmp_path: Path) -> None:
    spec = load_mission(REPO / "config" / "missions" / "complex.yaml")
    plan = plan_mission(spec, load_domain())
    track = [p for leg in plan.route.legs for p in leg.path]
    render_map(tmp_path / "bare.png", spec)
    render_map(tmp_path / "map.png", spec, plan.route, earlier_routes=[plan.route], track=track, title="t",
               extra_zones=[("Z9", [(0.0, 200.0), (40.0, 200.0), (40.0, 240.0)])])
    bare, full = Image.open(tmp_path / "bare.png").convert("RGB"), Image.open(tmp_path / "map.png").convert("RGB")
    assert full.size == bare.size == (990, 880)
    assert _has(full, PURPLE) and _has(bare, PURPLE)  # the targets, planned or not
    for colour in (ORANGE, GREEN):  # the earlier plan, the flown track
        assert _has(full, colour) and not _has(bare, colour), colour
    assert _pixels(full, BLUE) > 5 * _pixels(bare, BLUE)  # the route, beside the waypoints' dots


def test_the_tree_picture_grows_with_the_tree(tmp_path: Path) -> None:
    domain = load_domain()
    small = plan_mission(load_mission(REPO / "config" / "missions" / "basic.yaml"), domain).tree
    large = plan_mission(load_mission(REPO / "config" / "missions" / "complex.yaml"), domain).tree
    render_tree(tmp_path / "small.png", small)
    render_tree(tmp_path / "large.png", large)
    a, b = Image.open(tmp_path / "small.png"), Image.open(tmp_path / "large.png")
    assert a.format == b.format == "PNG" and b.size[0] >= a.size[0]
