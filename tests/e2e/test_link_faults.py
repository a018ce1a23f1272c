"""Link faults end to end (issue 7, item 8): loss, outages and a reboot on the vehicle's API link.

The faults are the simulator's own (``--loss``, ``--link-drop``, MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
from the ground-station link); the ground-station link stays clean, so the trace and a test's own
ground station see the vehicle as it is. Every verdict on what was flown comes from the trace,
never from the agent's word.

Timing: the agent's link timeouts are wall-clock seconds (a real vehicle's rate is 1), while the
simulator at speed-up S flies S vehicle seconds per wall second. The outage tests therefore run at
a lower speed-up with the agent's heartbeat timeout scaled to it, so that a 5 s and a 20 s outage
of vehicle time are what they would be on a real vehicle: longer than the heartbeat timeout.
"""

from __future__ import annotations

import asyncio
import json
import math
import re
import time

import pytest

from .checks import assert_completed_at_home, service_events
from .harness import AGENT_CONFIG, flight, of, progress, track

pytestmark = [pytest.mark.e2e]

ORIGIN = {"lat": 47.397742, "lon": 8.545594, "alt": 488.0}
ARDUPILOT_OFFSET = {"px4": 0, "ardupilot": 1}  # ArduPilot's item 0 is home


def mission(name: str, targets: list[dict]) -> dict:
    return {"version": 1, "name": name, "origin": ORIGIN, "home": [0, 0], "cruise_altitude": 30,
            "cruise_speed": 8, "safety_margin": 5, "finish": "return_home", "targets": targets}


def mission_uploads(trace: list[dict]) -> list[dict]:
    """The trace's mission (type 0) uploads over the agent's (API) link."""
    return [e for e in of(trace, "upload") if e["mission_type"] == 0 and e["link"] == "api"]


# --- 1. in-flight replan over a lossy link ------------------------------------------------------

LOSS_PCT = 20
# Mission-protocol timeouts are wall time on both ends, so a lossy transfer takes as many wall
# seconds at any speed-up; at 20x the vehicle would fly 20x as far meanwhile (a 3 s upload: 480 m).
# 5x keeps that within reach of a real link (a 3 s upload: 120 m).
LOSS_SPEEDUP = 5.0
LOSS_SEED = 7
LOSS_TARGETS = [
    {"id": "T1", "at": [-60, 420], "task": "photo"},
    {"id": "T2", "at": [260, 380], "task": "photo"},
    {"id": "T3", "at": [380, 40], "task": "photo"},
]
LOSS_NEW = {"id": "TN", "at": [120, 520], "task": "photo"}
# What an integrator sets for a link this bad: at 20 % loss each way one transfer of ~30 messages
# (upload and read-back) fails now and then (MAVSDK gives each message 250 ms and 5 retries, and a
# loaded CI machine adds its own delays); three failed attempts in a row did happen in CI, and
# then the mission never started. The replan's behaviour under test is the same with 6 attempts.
LOSS_AGENT_CONFIG = AGENT_CONFIG.replace("agent:\n", "agent:\n  upload_retries: 6\n")


@pytest.mark.timeout(200)
@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_replan_over_a_lossy_link_flies_a_whole_mission(flavour, tmp_path, flights) -> None:
    """20 % loss each way (seeded): an add_target in flight is uploaded (retried as needed) and
    the vehicle holds and flies a whole mission, the old or the new one, never a torn one."""
    async with flight(tmp_path, flavour, mission("e2e-loss", LOSS_TARGETS), registry=flights, speedup=LOSS_SPEEDUP,
                      agent_config=LOSS_AGENT_CONFIG,
                      sim_args=("--loss", str(LOSS_PCT), "--seed", str(LOSS_SEED))) as f:
        await f.wait_airborne(timeout=90)
        before = f.current_plan()["route"]["order"]
        reply = await f.send({"type": "add_target", "target": LOSS_NEW}, timeout=90)
        assert reply["result"] in ("replanned", "failed"), reply
        final_order = f.current_plan()["route"]["order"]
        if reply["result"] == "replanned":
            assert "TN" in final_order, final_order
        else:
            assert final_order == before, (before, final_order)
        await f.wait_finished(timeout=150)

    log = f.log_text()
    failed_attempts = re.findall(r"upload attempt (\d+)/(\d+) failed: (.*)", log)
    uploads = mission_uploads(f.trace)
    rejected = [u for u in uploads if not u["accepted"]]
    print(f"\n{flavour}: {len(uploads)} mission transfers seen by the vehicle, {len(rejected)} not "
          f"accepted ({[u['result'] for u in rejected]}), {len(failed_attempts)} agent upload attempts "
          f"failed ({[m[2][:80] for m in failed_attempts]}), reply {reply['result']}")

    # Every transfer the vehicle accepted left it holding the whole plan it was sent.
    for u in uploads:
        if u["accepted"]:
            assert u["held"] == u["count"] == u["received"], u
    # The vehicle ends holding a whole mission: the last transfer was accepted, and it is the plan
    # the agent says it flies (ArduPilot: plus its home item).
    assert uploads and uploads[-1]["accepted"], uploads[-3:]
    final = [s for s in f.statuses if s.get("state") == "online"][-1]
    assert uploads[-1]["held"] == progress(final)["items"] + ARDUPILOT_OFFSET[flavour], (uploads[-1], progress(final))
    # A transfer the vehicle did not accept in flight was followed by one it accepted before the
    # vehicle flew on past its current item (ArduPilot keeps a torn mix: the agent must replace it).
    for u in rejected:
        later = [v for v in uploads if v["t"] > u["t"] and v["accepted"]]
        assert later, f"a failed transfer at t={u['t']} left the vehicle with {u['held']} items to the end"
        if flavour == "ardupilot" and u["held"] != later[0]["count"]:
            reached = [e for e in of(f.trace, "item_reached") if u["t"] < e["t"] < later[0]["t"]]
            assert all(e["seq"] < u["held"] for e in reached), (u, reached)
    if flavour == "ardupilot" and reply["result"] == "failed":
        assert "previous mission restored" in log, "all attempts failed and the old mission was not put back"

    targets = {t["id"]: t for t in [*LOSS_TARGETS, LOSS_NEW]}
    flown = [targets[s] for s in final_order if s in targets]
    assert_completed_at_home(f, serviced=flown,
                             not_serviced=[] if "TN" in final_order else [LOSS_NEW])
    assert f.agent_exits == [0]


# --- 1b. an upload whose attempts fail while the vehicle flies on past a stop ---------------------

# Seen in CI (the test above, ArduPilot): each retry sent the plan made before the first attempt and
# set the vehicle back to its first item; T3, photographed meanwhile, was photographed twice more.
FADE_S = 25.0  # vehicle seconds of uplink fade from the in-flight upload's MISSION_COUNT
FADE_BEFORE_M = 70.0  # the event comes this far short of the plan's first stop (~9 s of flight)


@pytest.mark.timeout(200)
@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_an_upload_retried_after_the_vehicle_flew_past_a_stop_never_flies_it_again(flavour, tmp_path,
                                                                                        flights) -> None:
    """The uplink fades as an in-flight add_target's upload begins (telemetry still comes down): the
    attempts in the fade fail while the vehicle flies on and services the stop ahead. The attempt
    that gets through is planned from where the vehicle is by then: that stop is serviced once, the
    new target too, and the mission completes at home."""
    async with flight(tmp_path, flavour, mission("e2e-fade", LOSS_TARGETS), registry=flights, speedup=LOSS_SPEEDUP,
                      agent_config=LOSS_AGENT_CONFIG, sim_args=("--uplink-drop-on-upload", f"{FADE_S:g}")) as f:
        await f.wait_airborne(timeout=90)
        targets = {t["id"]: t for t in LOSS_TARGETS}
        first = targets[f.current_plan()["route"]["order"][0]]
        await f.wait_status(lambda s: math.dist(_xy(s), first["at"]) < FADE_BEFORE_M, timeout=60,
                            what=f"{FADE_BEFORE_M:g} m short of {first['id']}")
        reply = await f.send({"type": "add_target", "target": LOSS_NEW}, timeout=90)
        assert reply["result"] == "replanned", reply
        await f.wait_finished(timeout=150)

    (fade,) = of(f.trace, "uplink_drop")
    hits = service_events(f.trace, tuple(first["at"]), first["task"])
    assert hits and fade["t"] < hits[0]["t"] < fade["t"] + FADE_S, (fade, hits)  # serviced in the fade
    failed = re.findall(r"upload attempt (\d+)/(\d+) failed", f.log_text())
    assert failed, "no attempt failed: the fade missed the upload"
    print(f"\n{flavour}: {first['id']} serviced at t={hits[0]['t']} in the fade from t={fade['t']}; "
          f"{len(failed)} attempts failed")
    assert_completed_at_home(f, serviced=[*LOSS_TARGETS, LOSS_NEW])
    assert f.agent_exits == [0]


def _xy(status: dict) -> tuple[float, float]:
    p = status.get("position") or {}
    return (p.get("x_m", math.inf), p.get("y_m", math.inf))


# --- 2. link outages mid-mission ----------------------------------------------------------------

DROP_SPEEDUP = 5.0
# The agent's default heartbeat timeout (3 s) in wall seconds at this speed-up: a vehicle second
# is 1/5 of a wall second, so the drops below are as long, against the timeout, as on a real link.
DROP_AGENT_CONFIG = AGENT_CONFIG.replace("  connect_timeout_s: 30\n",
                                         f"  connect_timeout_s: 30\n  heartbeat_timeout_s: {3.0 / DROP_SPEEDUP:g}\n")
DROP_TARGET = {"id": "T1", "at": [0, 700], "task": "photo"}
# (at, seconds) of vehicle time: mid out-leg (take-off done by ~35 s, T1 reached at ~120 s) and
# mid way home (~125 s to ~210 s).
DROPS = [(55.0, 5.0), (145.0, 20.0)]


def outages(statuses: list[dict]) -> list[tuple[float, float]]:
    """(start, end) wall times of the spells in which the status said the vehicle link was lost
    (after it was first up: before that the agent is still connecting)."""
    spells, start, up = [], None, False
    for s in statuses:
        if s.get("state") != "online":
            continue
        connected = s["link"]["vehicle"]["connected"]
        up = up or connected
        if not up:
            continue
        if not connected and start is None:
            start = s["_wall"]
        elif connected and start is not None:
            spells.append((start, s["_wall"]))
            start = None
    if start is not None:
        spells.append((start, math.inf))
    return spells


@pytest.mark.timeout(150)
@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_link_outages_mid_leg_are_reported_and_ridden_out(flavour, tmp_path, flights) -> None:
    """A 5 s and a 20 s outage of the API link mid-leg: the status says the link is lost and back,
    the autopilot flies on, the agent does not replan, re-launch or lose the mission."""
    drop_args = tuple(a for at, length in DROPS for a in ("--link-drop", f"{at:g}:{length:g}"))
    async with flight(tmp_path, flavour, mission("e2e-drops", [DROP_TARGET]), registry=flights,
                      speedup=DROP_SPEEDUP, agent_config=DROP_AGENT_CONFIG, sim_args=drop_args) as f:
        airborne = await f.wait_airborne(timeout=60)
        replans_before = progress(airborne)["replans"]
        await f.wait_finished(timeout=120)

    trace = f.trace
    # The drops fell mid-leg: airborne in the mission, at cruise speed, no item reached meanwhile.
    samples = track(trace)
    for at, length in DROPS:
        inside = [e for e in samples if at <= e["t"] <= at + length]
        assert inside and all(e["speed"] > 4.0 and e["alt"] > 20.0 for e in inside), \
            f"the drop at {at} s is not mid-leg: {inside[:1]} .. {inside[-1:]}"
        assert not [e for e in of(trace, "item_reached") if at <= e["t"] <= at + length], f"waypoint in drop {at}"

    spells = outages(f.statuses)
    reported = [round((end - start) * DROP_SPEEDUP, 1) for start, end in spells]
    print(f"\n{flavour}: outages reported by the status, in vehicle seconds: {reported} "
          f"(drops {[length for _, length in DROPS]} s, heartbeat timeout 3 s)")
    assert len(spells) == len(DROPS), f"the status reported {len(spells)} outages: {reported}"
    assert all(math.isfinite(end) for _, end in spells), "the link never came back in the status"
    # Lost from the heartbeat timeout to the end of the drop: ~2 s and ~17 s (one status period slack).
    assert 0 < reported[0] <= 5.0 + 2.5, reported
    assert 10.0 <= reported[1] <= 20.0 + 2.5, reported

    log = f.log_text()
    assert not re.findall(r"umca\.agent: supervision: .*", log), re.findall(r"umca\.agent: supervision: .*", log)
    final = [s for s in f.statuses if s.get("state") == "online"][-1]
    assert progress(final)["replans"] == replans_before, (replans_before, progress(final)["last_replan"])
    assert log.count("vehicle: ardupilot autopilot") + log.count("vehicle: px4 autopilot") == 1, "reconnected"
    assert_completed_at_home(f, serviced=[DROP_TARGET])
    assert f.agent_exits == [0]


# --- 3. an autopilot reboot on the ground -------------------------------------------------------

REBOOT_TARGET = {"id": "T1", "at": [0, 150], "task": "photo"}
MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN = 246


def reboot_from_ground_station(port: int) -> int | None:
    """A ground station on the (clean) GCS link sends 246 param1=1; the COMMAND_ACK result."""
    import os

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    try:
        assert gcs.wait_heartbeat(timeout=10) is not None, "no heartbeat on the GCS link"
        end = time.monotonic() + 5.0
        while time.monotonic() < end:
            gcs.mav.command_long_send(1, 1, MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0, 1, 0, 0, 0, 0, 0, 0)
            ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0,
                                 condition=f"COMMAND_ACK.command=={MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN}")
            if ack is not None:
                return int(ack.result)
        return None
    finally:
        gcs.close()


def fresh_positions(statuses: list[dict]) -> int:
    """How many different raw fixes (the last GLOBAL_POSITION_INT's lat/lon, not the filtered
    estimate, which moves by itself) these statuses report: GPS noise moves a fresh one."""
    return len({(s["position"]["lat"], s["position"]["lon"]) for s in statuses
                if s.get("state") == "online" and s.get("position")})


@pytest.mark.timeout(120)
@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_reboot_on_the_ground_after_landing(flavour, tmp_path, flights) -> None:
    """Reboot after the mission landed: the agent sees it, telemetry comes back in the status
    (ArduPilot: only because the agent asks for its streams again), and nothing launches."""
    async with flight(tmp_path, flavour, mission("e2e-reboot", [REBOOT_TARGET]), registry=flights,
                      sim_args=("--gps-noise", "0.5")) as f:
        await f.wait_finished(timeout=60)
        await asyncio.sleep(1.0)
        n_before = len(f.statuses)
        assert fresh_positions(f.statuses[-8:]) >= 3, "telemetry not fresh before the reboot"
        result = await asyncio.to_thread(reboot_from_ground_station, f.sim.gcs_port)
        assert result == 0, f"reboot refused: MAV_RESULT {result}"
        rebooted_wall = time.monotonic()  # the observer's clock (``_wall``)

        # Telemetry fresh again: 2 s of statuses (8), all from after the reboot, showing a moving
        # (noisy) position; what was buffered before it does not count.
        def fresh_again():  # type: ignore[no-untyped-def]
            after = [s for s in f.statuses if s.get("state") == "online" and s["_wall"] > rebooted_wall + 0.3]
            return len(after) >= 8 and fresh_positions(after[-8:]) >= 4 and after[-1]
        await f._wait(fresh_again, 20, "fresh telemetry after the reboot")
        back_s = time.monotonic() - rebooted_wall - 2.0  # minus the 2 s window
        await asyncio.sleep(2.0)  # would anything launch now?
        after = [s for s in f.statuses[n_before:] if s.get("state") == "online"]

    trace = f.trace
    reboot = of(trace, "reboot")
    assert len(reboot) == 1, reboot
    t_reboot = reboot[0]["t"]
    log = f.log_text()
    print(f"\n{flavour}: telemetry fresh again in the status ~{back_s:.1f} s (wall) after the reboot")
    assert "vehicle: the autopilot rebooted" in log, "the agent did not see the reboot"
    if flavour == "ardupilot":
        assert "requesting the telemetry streams again" in log
    assert all(s["armed"] is False for s in after), [s["armed"] for s in after]
    assert all(s["battery"] for s in after[-8:]), "no battery in the status after the reboot"
    assert len(of(trace, "takeoff_started")) == 1, of(trace, "takeoff_started")
    assert not [e for e in of(trace, "armed") if e["armed"] and e["t"] > t_reboot], "armed after the reboot"
    assert not [e for e in of(trace, "command") if e["t"] > t_reboot and e["command"] in (400, 22, 300)
                and e.get("params", [0])[0] != 0], "arm/take-off/start sent after the reboot"
    assert len(service_events(trace, tuple(REBOOT_TARGET["at"]), "photo")) == 1
    assert progress(after[-1])["phase"] == "finished"
    assert f.agent_exits == [0]


# --- 4. the safety lane over the lossy link (issue 8) -------------------------------------------

SAFETY_BUDGET_MS = 200.0
LATENCY = re.compile(r"(mode hold|upload \(return home: operator request\)) commanded for event (\S+), (\d+) ms")


async def _while_an_upload_is_retried(f, safety: str) -> tuple[str, str]:
    """Send add_target, then ``safety`` while the replan's upload is still in progress over the
    lossy link; return both event ids. Tries new targets until one's upload is caught in flight."""
    for k in range(6):
        change = {"v": 1, "id": f.new_id("add"), "type": "add_target",
                  "target": {"id": f"TS{k}", "at": [200 + 40 * k, 300], "task": "photo"}}
        await f.send_raw(json.dumps(change).encode())
        await asyncio.sleep(0.3)  # the transfer is under way: each lost item costs MAVSDK a retry
        if change["id"] not in f.replies:
            event_id = f.new_id(safety)
            await f.send_raw(json.dumps({"v": 1, "id": event_id, "type": safety}).encode())
            return change["id"], event_id
        await f.reply(change["id"])
    raise AssertionError("no upload was still in progress 0.3 s after its event, six times over")


def _commanded(f, event_id: str) -> list[tuple[str, int]]:
    return [(what, int(ms)) for what, eid, ms in LATENCY.findall(f.log_text()) if eid == event_id]


@pytest.mark.timeout(240)
async def test_pause_and_return_home_are_commanded_within_200_ms_during_a_lossy_upload(tmp_path, flights) -> None:
    """One flight over 20 % loss: a pause during a replan's upload, resume, then a return home
    during the next replan's upload. Each cancels the upload and is commanded within 200 ms."""
    # The retry budget of the other lossy flights: with the default 3, a loaded machine's slower replies
    # once exhausted the first upload (no take-off, the test timed out before any safety event).
    async with flight(tmp_path, "ardupilot", mission("e2e-safety", LOSS_TARGETS), registry=flights,
                      speedup=LOSS_SPEEDUP, agent_config=LOSS_AGENT_CONFIG,
                      sim_args=("--loss", str(LOSS_PCT), "--seed", str(LOSS_SEED))) as f:
        await f.wait_airborne(timeout=90)
        results = {}
        for safety in ("pause", "return_home"):
            change_id, safety_id = await _while_an_upload_is_retried(f, safety)
            superseded = await f.reply(change_id, timeout=60)
            answer = await f.reply(safety_id, timeout=60)
            results[safety] = (_commanded(f, safety_id), superseded, answer)
            print(f"\n{safety}: {results[safety][0]}; the replan: {superseded['result']} "
                  f"({superseded.get('reason')}); {safety}: {answer['result']} {answer.get('reason') or ''}")
            if safety == "pause":
                assert (await f.send({"type": "resume"}, timeout=60))["result"] == "accepted"
        await f.wait_finished(timeout=150)
    for safety, (commanded, superseded, answer) in results.items():
        assert commanded, f"no command logged for {safety}"
        assert commanded[0][1] <= SAFETY_BUDGET_MS, (safety, commanded)
        assert superseded["result"] == "failed" and f"superseded by {safety}" in superseded["reason"], superseded
        assert answer["result"] == "accepted", (safety, answer)
    # The pause held the vehicle (MAVSDK's hold is ArduCopter's BRAKE or LOITER) until the resume.
    modes = [e["mode"] for e in of(f.trace, "mode")]
    assert any(m in ("BRAKE", "LOITER") for m in modes), modes
    # The return home was flown by a zone-free route and landed at home; one take-off in all.
    assert_completed_at_home(f, serviced=[], not_serviced=[])
