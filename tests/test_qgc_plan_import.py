"""Our QGroundControl ``.plan`` is read by a tool that is not ours: MAVSDK 4's importer, and the
imported mission is accepted by a vehicle (the simulated one) exactly as the agent's own upload."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync

from umca.agent.mission_io import load_mission
from umca.sitl_scripts.sim.harness import running_sim

REPO = Path(__file__).resolve().parents[1]
COMPLEX = REPO / "config" / "missions" / "complex.yaml"


async def test_mavsdk_imports_the_plan_and_the_vehicle_takes_it(tmp_path: Path) -> None:
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "umca.agent.cli", "plan", str(COMPLEX), "--out", str(out),
                           "--no-images"],
                          capture_output=True, text=True, cwd=REPO, timeout=60)
    assert done.returncode == 0, done.stderr
    report = json.loads((out / "plan.json").read_text())
    spec = load_mission(COMPLEX)
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with running_sim(flavour="px4", speedup=10, trace=tmp_path / "trace.jsonl") as sim, Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(sim.connection_url)
        system = await mavsdk.first_autopilot(timeout_s=10)
        assert system is not None
        mission = MissionRawAsync(system)
        imported = await mission.import_qgroundcontrol_mission(str(out / "mission.plan"))
        items = list(imported.mission_items)
        assert [i.command for i in items] == [i["command"] for i in report["items"]]
        for ours, theirs in zip(report["items"], items, strict=True):
            if ours["frame"] == 6:  # positions survive the file format to the 1e-7 degree
                assert abs(theirs.x - ours["x"]) <= 1 and abs(theirs.y - ours["y"]) <= 1
                assert abs(theirs.z - ours["z"]) < 1e-3
        fence = list(imported.geofence_items)
        zone = spec.no_fly_zones[0]
        assert len(fence) == len(zone.polygon)
        assert {i.command for i in fence} == {5002} and {int(i.param1) for i in fence} == {len(zone.polygon)}
        await mission.upload_geofence(fence)
        await mission.upload_mission(items)
        held = await mission.download_mission()
        assert [i.command for i in held] == [i.command for i in items]
    uploads = [e for e in sim.events("upload") if e["mission_type"] == 0]
    assert uploads and uploads[-1]["accepted"] is True and uploads[-1]["count"] == len(items)
