"""Real-SITL fixtures: the autopilot's own SITL through the project's launcher (``umca sim --external``).

Skipped, in one line, unless ``ARDUPILOT_DIR`` (a source tree with ``build/sitl/bin/arducopter``)
or ``ARDUPILOT_BIN`` (the binary) is set, or ``PX4_AUTOPILOT_DIR`` (a PX4-Autopilot checkout built
with ``make px4_sitl``). Each test gets its own SITL on free ports (a wiped EEPROM, its console and
files in the test's directory), a pilot's ground station on its second serial port, and on failure
the agent's log tail and the SITL's last status texts.
"""

from __future__ import annotations

import json
import os
import random
import socket
from collections.abc import AsyncIterator, Iterator

import pytest
from e2e.conftest import flights, pytest_runtest_makereport  # noqa: F401  (logs on failure)
from e2e.harness import FRAME, ORIGIN

from umca.sitl_scripts.sim.harness import SimHandle, running_external

from .ground_station import GroundStation

HAS_ARDUPILOT = bool(os.environ.get("ARDUPILOT_DIR") or os.environ.get("ARDUPILOT_BIN"))
HAS_PX4 = bool(os.environ.get("PX4_AUTOPILOT_DIR"))
NEITHER = "real SITL: set ARDUPILOT_DIR or ARDUPILOT_BIN (PX4: PX4_AUTOPILOT_DIR)"
MISSING = {"ardupilot": "ArduPilot SITL: set ARDUPILOT_DIR or ARDUPILOT_BIN",
           "px4": "PX4 SITL: set PX4_AUTOPILOT_DIR"}


def require(autopilot: str) -> None:
    """Skip the calling test module unless ``autopilot``'s SITL is configured. With none set, every
    module skips from this one line with the same reason: ``-rs`` shows a single line."""
    if not (HAS_ARDUPILOT or HAS_PX4):
        pytest.skip(NEITHER, allow_module_level=True)
    if not {"ardupilot": HAS_ARDUPILOT, "px4": HAS_PX4}[autopilot]:
        pytest.skip(MISSING[autopilot], allow_module_level=True)

SPEEDUP = 5.0
HOME = f"{ORIGIN['lat']},{ORIGIN['lon']},{ORIGIN['alt']:g}"


def free_instance() -> int:
    """An ArduPilot ``-I N`` whose RC-input port (UDP 5501 + 10 N, the only one it binds with
    serial0/1 as UDP clients and serial2 closed) is free right now."""
    for n in random.sample(range(1, 200), 199):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("0.0.0.0", 5501 + 10 * n))
            except OSError:
                continue
            return n
    raise RuntimeError("no free ArduPilot SITL instance")


@pytest.fixture
async def ardupilot_sitl(tmp_path) -> AsyncIterator[SimHandle]:
    """A running ArduCopter SITL (``--model +``, speed-up 5, home = the missions' origin); its
    console in ``arducopter.log``, its EEPROM and dataflash logs in ``sitl/``."""
    require("ardupilot")
    async with running_external("ardupilot", speedup=SPEEDUP, instance=free_instance(), home=HOME,
                                workdir=tmp_path / "sitl", log=tmp_path / "arducopter.log") as sitl:
        yield sitl


@pytest.fixture
async def px4_sitl(tmp_path) -> AsyncIterator[SimHandle]:
    """A running PX4 SITL (SIH quadrotor); PX4 keeps its own ports 14540/14550."""
    require("px4")
    async with running_external("px4", speedup=SPEEDUP, home=HOME, api_port=14540, gcs_port=14550,
                                workdir=tmp_path / "px4", log=tmp_path / "px4.log") as sitl:
        yield sitl


def _ground_station(request: pytest.FixtureRequest, sitl: SimHandle) -> Iterator[GroundStation]:
    gcs = GroundStation(sitl.gcs_url, FRAME)
    gcs.start()
    yield gcs
    gcs.close()
    gcs.save(request.getfixturevalue("tmp_path") / "ground_truth.jsonl")
    report = getattr(request.node, "_e2e_call", None)
    if report is not None and report.failed:
        print("\n===== SITL status texts (ground-station link) =====")
        for t, text in gcs.texts[-40:]:
            print(f"{t:.1f} {text}")


@pytest.fixture(autouse=True)
def keep_mqtt_record(tmp_path, flights) -> Iterator[None]:  # noqa: F811  (the e2e fixture)
    """Everything the agent published, as JSON lines in ``mqtt.jsonl`` beside its log."""
    yield
    with (tmp_path / "mqtt.jsonl").open("w") as out:
        for f in flights:
            for kind, items in (("status", f.statuses), ("plan", f.plans), ("error", f.errors),
                                ("reply", list(f.replies.values()))):
                for item in items:
                    out.write(json.dumps({"kind": kind, **item}) + "\n")


@pytest.fixture
def ardupilot_gcs(request: pytest.FixtureRequest, ardupilot_sitl: SimHandle) -> Iterator[GroundStation]:
    """The pilot's ground station on the ArduPilot SITL's serial1, recording from boot."""
    yield from _ground_station(request, ardupilot_sitl)


@pytest.fixture
def px4_gcs(request: pytest.FixtureRequest, px4_sitl: SimHandle) -> Iterator[GroundStation]:
    yield from _ground_station(request, px4_sitl)
