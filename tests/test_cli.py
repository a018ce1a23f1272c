"""The command line as a user meets it: real processes, real files, exit codes and one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
COMPLEX = REPO / "config" / "missions" / "complex.yaml"


def umca(*args: str, cwd: Path | None = None, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "umca.agent.cli", *args], capture_output=True, text=True,
                          cwd=cwd or REPO, timeout=timeout)


def one_line_error(result: subprocess.CompletedProcess[str]) -> str:
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, f"expected one line on stderr, got: {result.stderr!r}"
    assert "Traceback" not in result.stderr
    return lines[0]


@pytest.mark.parametrize("command", ["plan", "run", "demo", "sim", "inject", "console"])
def test_every_subcommand_has_help(command: str) -> None:
    result = umca(command, "--help")
    assert result.returncode == 0
    assert "usage: umca " + command in result.stdout


def test_top_level_help_lists_the_subcommands() -> None:
    result = umca("--help")
    assert result.returncode == 0
    for command in ("plan", "run", "demo", "sim", "inject", "console"):
        assert command in result.stdout


def test_plan_writes_the_documents(tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = umca("plan", str(COMPLEX), "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "8 stops in order" in result.stdout
    plan = json.loads((out / "mission.plan").read_text())
    assert plan["fileType"] == "Plan" and plan["mission"]["version"] == 2
    items = plan["mission"]["items"]
    assert items[0]["command"] == 22 and items[-1]["command"] == 20
    assert all(len(i["params"]) == 7 and i["type"] == "SimpleItem" for i in items)
    fence = plan["geoFence"]["polygons"]
    assert len(fence) == 1 and fence[0]["inclusion"] is False and len(fence[0]["polygon"]) == 4
    report = json.loads((out / "plan.json").read_text())
    assert report["ok"] is True and report["summary"]["order_exact"] is True
    assert set(report["timings_ms"]) >= {"world", "decision", "task_planning", "path_planning", "trajectory", "total"}
    assert report["tree"]["root"]["goal"] == "mission_accomplished"
    assert (out / "tree.dot").read_text().startswith("digraph")
    for png in ("map.png", "tree.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _write(tmp_path: Path, name: str, data: object) -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return path


def _base() -> dict:
    return yaml.safe_load(COMPLEX.read_text())


@pytest.mark.parametrize(("mutate", "expected"), [
    (lambda m: m["targets"][0].update(task="dance"), "targets[0].task: unknown task 'dance'"),
    (lambda m: m["obstacles"][0].update(polygon=[[0, 0], [10, 10], [10, 0], [0, 10]]),
     "obstacles[0].polygon: self-intersecting"),
    (lambda m: m["targets"][1].update(id="W1"), "duplicate id 'W1'"),
    (lambda m: m["targets"][0].update(after=["T2"]) or m["targets"][1].update(after=["T1"]), "ordering cycle"),
    (lambda m: m.update(cruise_speed="fast"), "cruise_speed: expected a number"),
    (lambda m: m.pop("origin"), "origin: missing"),
    (lambda m: m.update(waypionts=[]), "waypionts: unknown key"),
])
def test_bad_mission_files_get_one_line_and_exit_2(tmp_path: Path, mutate, expected: str) -> None:
    mission = _base()
    mutate(mission)
    result = umca("plan", str(_write(tmp_path, "bad.yaml", mission)), "--out", str(tmp_path / "o"), "--no-images")
    assert result.returncode == 2
    assert expected in one_line_error(result)


@pytest.mark.parametrize(("name", "text", "expected"), [
    ("broken.yaml", "origin: {lat: 47.3\nwaypoints: [", "invalid YAML at line"),
    ("broken.json", '{"origin": ', "invalid JSON at line"),
    ("list.yaml", "- 1\n- 2\n", "must hold a mapping"),
    ("binary.yaml", "\udcff", "not UTF-8"),
])
def test_unreadable_files_get_one_line(tmp_path: Path, name: str, text: str, expected: str) -> None:
    path = tmp_path / name
    if text == "\udcff":
        path.write_bytes(b"\xff\xfe\x00garbage")
    else:
        path.write_text(text)
    result = umca("plan", str(path), "--out", str(tmp_path / "o"))
    assert result.returncode == 2
    assert expected in one_line_error(result)


def test_missing_file(tmp_path: Path) -> None:
    result = umca("plan", str(tmp_path / "nope.yaml"))
    assert result.returncode == 2
    assert "no such file" in one_line_error(result)


def test_infeasible_mission_exits_1_and_leaves_no_success_files(tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert umca("plan", str(COMPLEX), "--out", str(out), "--no-images").returncode == 0
    assert (out / "mission.plan").exists()
    mission = _base()
    x, y = mission["targets"][1]["at"]
    outer = [[x - 40, y - 40], [x + 40, y - 40], [x + 40, y + 40], [x - 40, y + 40]]
    # A ring-shaped zone as four bars around T2 (zones are simple polygons).
    bars = [
        [outer[0], outer[1], [x + 40, y - 25], [x - 40, y - 25]],
        [[x - 40, y + 25], [x + 40, y + 25], outer[2], outer[3]],
        [[x - 40, y - 25], [x - 25, y - 25], [x - 25, y + 25], [x - 40, y + 25]],
        [[x + 25, y - 25], [x + 40, y - 25], [x + 40, y + 25], [x + 25, y + 25]],
    ]
    mission["obstacles"] = [o for o in mission["obstacles"] if o["id"] != "O4"]
    mission["no_fly_zones"] = [{"id": f"ZR{k}", "polygon": bar} for k, bar in enumerate(bars)]
    result = umca("plan", str(_write(tmp_path, "m.yaml", mission)), "--out", str(out), "--no-images")
    assert result.returncode == 1
    line = one_line_error(result)
    assert "infeasible mission" in line and "T2 unreachable" in line and "ZR" in line
    assert not (out / "mission.plan").exists() and not (out / "plan.json").exists()
    failure = json.loads((out / "failure.json").read_text())
    assert failure["ok"] is False and "T2" in failure["reason"]


def test_geojson_zones_become_fence_polygons(tmp_path: Path) -> None:
    zones = {"type": "FeatureCollection", "features": [{
        "type": "Feature", "properties": {"id": "ZG"},
        "geometry": {"type": "Polygon", "coordinates": [[
            [8.5490, 47.3990], [8.5495, 47.3990], [8.5495, 47.3993], [8.5490, 47.3993], [8.5490, 47.3990]]]},
    }]}
    path = tmp_path / "zones.geojson"
    path.write_text(json.dumps(zones))
    out = tmp_path / "out"
    result = umca("plan", str(COMPLEX), "--zones", str(path), "--out", str(out), "--no-images")
    assert result.returncode == 0, result.stderr
    polygons = json.loads((out / "mission.plan").read_text())["geoFence"]["polygons"]
    assert len(polygons) == 2
    lats = [p[0] for p in polygons[1]["polygon"]]
    assert min(lats) == pytest.approx(47.3990, abs=1e-6) and max(lats) == pytest.approx(47.3993, abs=1e-6)


def test_run_with_a_bad_config_exits_2(tmp_path: Path) -> None:
    config = _write(tmp_path, "agent.yaml", {"mqtt": {"port": 0}})
    result = umca("run", "--config", str(config))
    assert result.returncode == 2
    assert "mqtt.port" in one_line_error(result)


def test_run_with_a_bad_mission_exits_2(tmp_path: Path) -> None:
    mission = _base()
    mission["targets"][0]["task"] = "dance"
    result = umca("run", "--mission", str(_write(tmp_path, "m.yaml", mission)), "--state-dir", str(tmp_path / "s"))
    assert result.returncode == 2
    assert "unknown task 'dance'" in one_line_error(result)


def test_run_with_a_bad_vehicle_url_exits_2(tmp_path: Path) -> None:
    result = umca("run", "--vehicle-url", "tcp://127.0.0.1:5760", "--state-dir", str(tmp_path / "s"))
    assert result.returncode == 2
    assert "--vehicle-url" in one_line_error(result)


def test_demo_rejects_a_bad_speedup() -> None:
    result = umca("demo", "--speedup", "-3")
    assert result.returncode == 2
    assert "--speedup" in one_line_error(result)


def umca_without(blocked: tuple[str, ...], *args: str) -> subprocess.CompletedProcess[str]:
    """``umca`` as on a machine where ``blocked`` are not installed (a companion computer's base wheel)."""
    code = ("import sys\n"
            f"for name in {list(blocked)!r}: sys.modules[name] = None\n"
            "from umca.agent.cli import main\n"
            f"sys.exit(main({list(args)!r}))")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=60)


@pytest.mark.parametrize(("command", "extra"), [("console", "umca[console]"), ("demo", "umca[demo]"),
                                                ("inject", "umca-ground")])
def test_a_ground_command_without_the_ground_tools_says_what_to_install(command: str, extra: str) -> None:
    result = umca_without(("umca.ground",), command, "--vehicle-id", "uav1")
    assert result.returncode == 2, result.stderr
    assert one_line_error(result) == f"umca {command}: umca.ground is not installed here: pip install '{extra}'"


def test_the_base_wheels_help_lists_the_ground_commands_as_not_installed() -> None:
    result = umca_without(("umca.ground",), "--help")
    assert result.returncode == 0, result.stderr
    assert "not installed here: pip install 'umca[console]'" in " ".join(result.stdout.split())
    assert "run the onboard agent" in result.stdout


def test_a_command_whose_extra_is_missing_at_run_time_says_what_to_install(tmp_path: Path) -> None:
    # `umca sim` imports pymavlink when it runs (the umca[sim] extra), not at `umca --help`.
    result = umca_without(("pymavlink",), "sim", "--speedup", "5")
    assert result.returncode == 2, result.stderr
    assert one_line_error(result) == ("umca sim: the simulated vehicle needs the sim extra: pip install 'umca[sim]' "
                                      "(missing: pymavlink)")
