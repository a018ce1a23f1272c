"""Unit tests of the pure parts: geometry, flavours, missions, the vehicle in simulated time."""

from __future__ import annotations

import asyncio
import math
import os
import socket

os.environ.setdefault("MAVLINK20", "1")

import pytest
from hypothesis import given
from hypothesis import strategies as st

from umca.sitl_scripts.broker import LOOPBACK
from umca.sitl_scripts.sim import missions as M
from umca.sitl_scripts.sim.config import SimConfig, parse_home, parse_wind
from umca.sitl_scripts.sim.faults import DOWN, UP, LinkFaults
from umca.sitl_scripts.sim.flavour import (
    ACCEPTED,
    FAILED,
    INT32,
    REAL32,
    ArduPilotFlavour,
    PX4Flavour,
    make_flavour,
)
from umca.sitl_scripts.sim.geo import point_in_polygon, to_global, to_local
from umca.sitl_scripts.sim.harness import free_udp_port
from umca.sitl_scripts.sim.server import SimServer
from umca.sitl_scripts.sim.trace import Trace, read_trace
from umca.sitl_scripts.sim.vehicle import MS_ACTIVE, MS_COMPLETE, ON_GROUND, Active, Vehicle
from umca.sitl_scripts.sim.world import WorldError, load_world, parse_world

HOME = (47.397742, 8.545594, 488.0)


def local_item(v: Vehicle, seq: int, east: float, north: float, alt: float = 20.0,
               command: int = M.NAV_WAYPOINT, frame: int = M.FRAME_GLOBAL_REL_INT,
               mission_type: int = M.MISSION, **kw) -> M.MissionItem:
    lat, lon = to_global(HOME[0], HOME[1], east, north)
    return M.MissionItem(seq, frame, command, x=round(lat * 1e7), y=round(lon * 1e7),
                         z=alt, mission_type=mission_type, **kw)


def make(flavour: str = "px4", **cfg) -> Vehicle:
    """A vehicle; the arm refusal after the estimate (notes 7.11) and ArduCopter's wait from the
    estimate's origin to a position only where a test asks for them."""
    cfg.setdefault("arm_refusals", 0)
    cfg.setdefault("position_lag_s", 0.0)
    return Vehicle(SimConfig(flavour=flavour, home=HOME, **cfg), make_flavour(flavour))


def run(v: Vehicle, seconds: float, until=None) -> None:
    for _ in range(int(seconds * 50)):
        v.step(0.02)
        if until is not None and until(v):
            return


def upload(v: Vehicle, items: list[M.MissionItem], marked: int = -1) -> None:
    mtype = items[0].mission_type if items else M.MISSION
    v.on_upload_begin(mtype, len(items))
    for it in items:
        v.on_upload_item(it)
    v.on_upload_done(mtype, items, marked)


def square(v: Vehicle, home0: bool) -> list[M.MissionItem]:
    pts = [(0, 0, M.NAV_TAKEOFF), (0, 50, 16), (50, 50, 16), (50, 0, 16), (0, 0, 16)]
    items = [local_item(v, 0, 0, 0, 0, frame=M.FRAME_GLOBAL_INT)] if home0 else []
    for e, n, c in pts:
        items.append(local_item(v, len(items), e, n, command=c))
    return items


# --------------------------------------------------------------------------- geometry, config
@given(st.floats(-2000, 2000), st.floats(-2000, 2000))
def test_local_global_round_trip(east, north):
    lat, lon = to_global(HOME[0], HOME[1], east, north)
    e2, n2 = to_local(HOME[0], HOME[1], lat, lon)
    assert math.isclose(e2, east, abs_tol=1e-6) and math.isclose(n2, north, abs_tol=1e-6)


def test_point_in_polygon():
    square_ = [(0, 0), (10, 0), (10, 10), (0, 10)]
    assert point_in_polygon(5, 5, square_)
    assert not point_in_polygon(15, 5, square_)


def test_cli_value_parsers():
    assert parse_home("1.5,2.5,100") == (1.5, 2.5, 100.0)
    assert parse_wind("5,450") == (5.0, 90.0)
    for bad in ("1,2", "a,b,c", "95,0,0"):
        with pytest.raises(ValueError):
            parse_home(bad)
    with pytest.raises(ValueError):
        parse_wind("-1,0")


def test_world_file(tmp_path):
    f = tmp_path / "w.yaml"
    f.write_text("obstacles:\n  - name: barn\n    polygon: [[0,0],[10,0],[10,10]]\n")
    (obstacle,) = load_world(f)
    assert obstacle.name == "barn" and len(obstacle.polygon) == 3
    with pytest.raises(WorldError):
        parse_world({"obstacles": [{"polygon": [[0, 0], [1, 1]]}]})
    with pytest.raises(WorldError):
        load_world(tmp_path / "missing.yaml")


# --------------------------------------------------------------------------- flavours
def test_px4_custom_mode_encoding():
    px4 = PX4Flavour()
    mission = px4.mode("AUTO.MISSION")
    assert (mission.custom_mode >> 16) & 0xFF == 4 and (mission.custom_mode >> 24) & 0xFF == 4
    assert px4.mode_from_command(4, 4) == mission
    assert px4.mode_from_command(3, 7).name == "POSCTL"  # sub mode ignored outside AUTO


def test_ardupilot_copter_mode_numbers():
    ap = ArduPilotFlavour()
    numbers = {m.name: m.custom_mode for m in ap.modes}
    assert numbers["STABILIZE"] == 0 and numbers["ALT_HOLD"] == 2 and numbers["AUTO"] == 3
    assert numbers["GUIDED"] == 4 and numbers["LOITER"] == 5 and numbers["RTL"] == 6
    assert numbers["LAND"] == 9 and numbers["BRAKE"] == 17
    assert ap.mode_from_command(6, 0).name == "RTL"


def test_param_encodings():
    px4, ap = PX4Flavour(), ArduPilotFlavour()
    wire = px4.encode_param(1310988, INT32)  # PX4: int bits in the float
    assert px4.decode_param(wire, INT32) == 1310988 and wire != 1310988.0
    assert ap.encode_param(1500, INT32) == 1500.0  # ArduPilot: C cast
    assert px4.encode_param(2.5, REAL32) == 2.5
    assert ap.params["RTL_ALT"][1] == INT32


# --------------------------------------------------------------------------- mission transfer
def test_upload_in_order_with_current_marker():
    up = M.Upload(M.MISSION, 3, (255, 190), 0.0, strict_frames=True)
    assert up.start(0.0).request == 0
    v = make()
    items = [local_item(v, i, 0, 10 * i, current=int(i == 1)) for i in range(3)]
    assert up.on_item(items[0], 0.01).request == 1
    assert up.on_item(items[1], 0.02).request == 2
    out = up.on_item(items[2], 0.03)
    assert out.ack == M.ACCEPTED and out.current_seq == 1 and len(out.committed) == 3
    assert all(it.current == 0 for it in out.committed)


def test_upload_out_of_order_is_re_requested():
    v = make()
    up = M.Upload(M.MISSION, 3, (255, 190), 0.0, strict_frames=True)
    up.start(0.0)
    assert up.on_item(local_item(v, 2, 0, 0), 0.01).request == 0  # dropped, expected again
    assert up.on_item(local_item(v, 0, 0, 0), 0.02).request == 1
    assert up.expected == 1


def test_upload_timeouts_retry_then_cancel():
    up = M.Upload(M.MISSION, 2, (255, 190), 0.0, strict_frames=True)
    up.start(0.0)
    assert up.poll(0.1) is None
    requests = [up.poll(0.3 * (i + 1)) for i in range(5)]
    assert all(r is not None and r.request == 0 for r in requests)
    final = up.poll(2.0)
    assert final.ack == M.OPERATION_CANCELLED and final.failed and up.done


@pytest.mark.parametrize("item, result", [
    (M.MissionItem(0, 1, 16, x=1, y=1, z=10), M.UNSUPPORTED_FRAME),          # local NED frame
    (M.MissionItem(0, 6, 9999, x=1, y=1, z=10), M.UNSUPPORTED),              # unknown command
    (M.MissionItem(0, 6, 5002, x=1, y=1, z=10), M.UNSUPPORTED),              # fence in mission
    (M.MissionItem(0, 6, 16, x=950_000_000, y=1, z=10), M.INVALID_PARAM5_X),
    (M.MissionItem(0, 6, 178, param2=5), M.UNSUPPORTED_FRAME),               # PX4: DO needs MISSION
])
def test_item_validation(item, result):
    assert M.validate_item(item, strict_frames=True) == result


def test_fence_polygon_needs_three_vertices():
    two = [M.MissionItem(i, 5, 5002, param1=2, x=i, y=i, mission_type=M.FENCE) for i in range(2)]
    assert M.validate_plan(two) == M.INVALID_PARAM1
    three = [M.MissionItem(i, 5, 5002, param1=3, x=i, y=i, mission_type=M.FENCE)
             for i in range(3)]
    assert M.validate_plan(three) == M.ACCEPTED


def test_store_atomic_vs_in_place():
    old = [M.MissionItem(i, 6, 16, x=i, y=i) for i in range(6)]
    new0 = M.MissionItem(0, 6, 16, x=99, y=99)
    px4, ap = M.MissionStore(atomic=True), M.MissionStore(atomic=False)
    for store in (px4, ap):
        store.commit(M.MISSION, old)
        store.begin_upload(M.MISSION, 4)
        store.write_item(new0)  # ... and then the client goes silent
    assert px4.items(M.MISSION) == old
    assert len(ap.items(M.MISSION)) == 4 and ap.items(M.MISSION)[0] == new0


def test_plan_crc_changes_with_content():
    a = [M.MissionItem(0, 6, 16, x=1, y=2, z=3)]
    b = [M.MissionItem(0, 6, 16, x=1, y=2, z=4)]
    assert M.plan_crc32(a) != M.plan_crc32(b) and M.plan_crc32([]) == 0


# --------------------------------------------------------------------------- the vehicle
def texts(v: Vehicle) -> list[str]:
    return [o.args[1] for o in v.outbox if o.kind == "statustext"]


def test_ardupilot_refuses_arming_until_position_estimate():
    v = make("ardupilot", ekf_delay_s=3.0, arm_refusals=None)  # the flavour's default: 1
    run(v, 1.5)
    assert "PreArm: Need Position Estimate" in texts(v)  # reported while disarmed
    assert v.arm() == v.fl.arm_refused_result
    assert texts(v)[-1] == "Arm: Need Position Estimate"
    run(v, 2.0)
    assert v.ekf_ready
    v.outbox.clear()
    # notes 7.11: the first arm once the estimate is reported still fails, the next succeeds
    assert v.arm() == v.fl.arm_refused_result and texts(v) == ["Arm: Need Position Estimate"]
    assert v.arm() == ACCEPTED and v.armed


def test_ardupilot_refuses_takeoff_by_its_mode_and_estimate_not_a_window_after_arming():
    """Measured on ArduCopter SITL (2026-12-22, the paper campaign; notes 7.13): "EKF3 IMU0 origin
    set", then arming in STABILIZE accepted, "Mode change to GUIDED failed: requires position" until
    "EKF3 IMU0 is using GPS"; a vehicle ready and in GUIDED takes off at once after arming."""
    v = make("ardupilot", ekf_delay_s=0.5, position_lag_s=2.0)
    run(v, 0.7)
    assert "EKF3 IMU0 origin set" in texts(v) and not v.position_ok
    assert v.mode.name == "STABILIZE" and v.arm() == ACCEPTED  # no position needed in STABILIZE
    v.outbox.clear()
    assert v.set_mode(v.fl.mode("GUIDED"), "test") == FAILED
    assert texts(v) == ["Mode change to GUIDED failed: requires position"]
    v.outbox.clear()
    assert v.takeoff(10.0) == FAILED and texts(v) == []  # STABILIZE has no user take-off: no word
    assert v.disarm() == ACCEPTED
    run(v, 2.0)
    assert "EKF3 IMU0 is using GPS" in texts(v) and v.position_ok
    assert v.set_mode(v.fl.mode("GUIDED"), "test") == ACCEPTED
    assert v.arm() == ACCEPTED and v.takeoff(10.0) == ACCEPTED  # at once after arming
    run(v, 20.0, until=lambda v: v.pos[2] > 9.5)
    assert v.pos[2] > 9.5


def test_ardupilot_guided_asked_before_the_origin_stays_stabilize_and_never_takes_off():
    """notes 7.13: GUIDED requested before the EKF origin: the mode stays STABILIZE, arming works,
    and every NAV_TAKEOFF is FAILED (140 s measured) until someone asks for GUIDED again."""
    v = make("ardupilot", ekf_delay_s=0.5, position_lag_s=1.0)
    assert v.set_mode(v.fl.mode("GUIDED"), "test") == FAILED
    run(v, 2.0)
    assert v.position_ok and v.mode.name == "STABILIZE" and v.arm() == ACCEPTED
    for _ in range(5):
        assert v.takeoff(10.0) == FAILED
        run(v, 1.0)
    assert v.set_mode(v.fl.mode("GUIDED"), "test") == ACCEPTED and v.takeoff(10.0) == ACCEPTED


def test_an_injected_takeoff_refusal_after_arming_and_none_by_default():
    v = make("ardupilot", ekf_delay_s=0.5, takeoff_refusal_s=3.0, seed=7)
    run(v, 1.0)
    v.set_mode(v.fl.mode("GUIDED"), "test")
    assert v.arm() == ACCEPTED
    window = v.takeoff_refused_until - v.armed_since
    assert 0.75 * 3.0 <= window <= 1.25 * 3.0  # seeded
    assert v.takeoff(10.0) == FAILED
    run(v, window + 0.1)
    assert v.takeoff(10.0) == ACCEPTED
    for flavour in ("ardupilot", "px4"):
        d = make(flavour, ekf_delay_s=0.5)
        run(d, 1.5)
        if flavour == "ardupilot":
            d.set_mode(d.fl.mode("GUIDED"), "test")
        assert d.arm() == ACCEPTED and d.takeoff(float("nan") if flavour == "px4" else 10.0) == ACCEPTED


def test_ardupilot_arm_then_auto_sits_and_disarms():
    v = make("ardupilot", ekf_delay_s=0.5)
    run(v, 1.0)
    upload(v, square(v, home0=True))
    assert v.arm() == ACCEPTED
    assert v.mission_start() == ACCEPTED and v.mode.name == "AUTO"
    run(v, 9.0)
    assert v.armed and v.pos[2] == 0.0  # sits at zero throttle
    run(v, 2.0)
    assert not v.armed  # DISARM_DELAY (10 s)


def test_ardupilot_auto_options_allow_ground_start():
    v = make("ardupilot", ekf_delay_s=0.5)
    v.params["AUTO_OPTIONS"][0] = 3
    run(v, 1.0)
    upload(v, square(v, home0=True))
    assert v.mission_start() == ACCEPTED
    assert v.arm() == ACCEPTED  # arming in AUTO allowed by bit 0
    run(v, 120.0, until=lambda v: v.mission_state == MS_COMPLETE)
    assert v.mission_state == MS_COMPLETE and v.airborne


def test_ardupilot_auto_without_takeoff_item_refused_on_ground():
    v = make("ardupilot", ekf_delay_s=0.5)
    run(v, 1.0)
    items = square(v, home0=True)
    del items[1]
    items = [M.MissionItem(i, it.frame, it.command, x=it.x, y=it.y, z=it.z)
             for i, it in enumerate(items)]
    upload(v, items)
    v.set_mode(v.fl.mode("GUIDED"), "test")
    assert v.arm() == ACCEPTED
    assert v.mission_start() != ACCEPTED
    assert v.mode.name == "GUIDED"


def test_px4_mission_from_ground_takes_off_and_ends_in_hold():
    v = make("px4")
    run(v, 1.5)
    upload(v, [local_item(v, i, e, n) for i, (e, n) in enumerate([(0, 30), (30, 30)])])
    assert v.arm() == ACCEPTED and v.mission_start() == ACCEPTED
    run(v, 120.0, until=lambda v: v.mission_state == MS_COMPLETE)
    assert v.mission_state == MS_COMPLETE and v.mode.name == "AUTO.LOITER"
    assert math.hypot(v.pos[0] - 30, v.pos[1] - 30) < 3 and abs(v.pos[2] - 20) < 1.5


def _fly_to_item(v: Vehicle, seq: int) -> None:
    run(v, 200.0, until=lambda v: v.cur >= seq)
    assert v.cur == seq


def test_px4_in_flight_upload_continues_at_marked_item():
    v = make("px4")
    run(v, 1.5)
    upload(v, [local_item(v, i, 0, 40 * i) for i in range(5)])
    v.arm()
    v.mission_start()
    _fly_to_item(v, 2)
    new = [local_item(v, i, 100 + 10 * i, 0) for i in range(4)]
    upload(v, new, marked=3)
    assert v.cur == 3 and v.active.seq == 3  # flies to the marked item at once
    assert v.active.target[0] == pytest.approx(130, abs=0.5)


def test_px4_in_flight_upload_without_marker_clamps_old_index():
    v = make("px4")
    run(v, 1.5)
    upload(v, [local_item(v, i, 0, 40 * i) for i in range(6)])
    v.arm()
    v.mission_start()
    _fly_to_item(v, 4)
    upload(v, [local_item(v, i, 50, 10 * i) for i in range(3)])
    assert v.cur == 2 and v.active.seq == 2


def test_ardupilot_in_flight_upload_keeps_current_item_until_set():
    v = make("ardupilot", ekf_delay_s=0.5)
    run(v, 1.0)
    v.params["AUTO_OPTIONS"][0] = 3
    upload(v, [local_item(v, 0, 0, 0, 0, frame=0)] +
           [local_item(v, i, 0, 40 * i, command=M.NAV_TAKEOFF if i == 1 else 16)
            for i in range(1, 6)])
    v.mission_start()
    v.arm()
    _fly_to_item(v, 3)
    old_target = v.active.target
    upload(v, [local_item(v, 0, 0, 0, 0, frame=0)] +
           [local_item(v, i, -60, 10 * i) for i in range(1, 6)], marked=1)
    assert v.cur == 3 and v.active.target == old_target  # the copy keeps flying
    assert v.set_current(1) == ACCEPTED
    assert v.active.seq == 1 and v.active.target[0] == pytest.approx(-60, abs=0.5)


def test_fence_breach_recorded_and_px4_holds(tmp_path):
    trace = Trace(str(tmp_path / "t.jsonl"))
    v = Vehicle(SimConfig(home=HOME), PX4Flavour(), trace)
    run(v, 1.5)
    fence = [local_item(v, i, e, n, 0, command=M.FENCE_POLY_EXCLUSION, param1=4,
                        mission_type=M.FENCE, frame=M.FRAME_GLOBAL_INT)
             for i, (e, n) in enumerate([(-20, 40), (20, 40), (20, 60), (-20, 60)])]
    upload(v, fence)
    upload(v, [local_item(v, 0, 0, 100)])
    v.arm()
    v.mission_start()
    run(v, 60.0, until=lambda v: v.in_breach)
    run(v, 5.0)
    trace.close()
    breaches = [e for e in read_trace(str(tmp_path / "t.jsonl")) if e["ev"] == "fence_breach"]
    assert len(breaches) == 1 and breaches[0]["action"] == "hold"
    assert v.mode.name == "AUTO.LOITER" and 35 < v.pos[1] < 70


def test_ardupilot_fence_only_enforced_when_enabled():
    for enable, expect_mode in ((0, "AUTO"), (1, "LAND")):
        v = make("ardupilot", ekf_delay_s=0.5)
        v.params["FENCE_ENABLE"][0] = enable
        v.params["AUTO_OPTIONS"][0] = 3
        run(v, 1.0)
        upload(v, [local_item(v, i, 0, 0, 0, command=M.FENCE_CIRCLE_EXCLUSION, param1=10,
                              mission_type=M.FENCE, frame=M.FRAME_GLOBAL_INT)
                   for i in range(1)])
        v.fence[0].circle = (0.0, 40.0, 10.0)
        upload(v, [local_item(v, 0, 0, 0, 0, frame=0), local_item(v, 1, 0, 0, 10, command=22),
                   local_item(v, 2, 0, 80)])
        v.mission_start()
        v.arm()
        run(v, 60.0, until=lambda v: v.in_breach)
        assert v.in_breach and v.mode.name == expect_mode


def test_low_battery_failsafe_returns_home():
    v = make("px4", battery_wh=3.0)
    run(v, 1.5)
    upload(v, [local_item(v, 0, 0, 300)])
    v.arm()
    v.mission_start()
    run(v, 300.0, until=lambda v: v.battery_failsafe)
    assert v.battery_failsafe and v.mode.name == "AUTO.RTL"


def test_gps_noise_only_on_reported_position_and_seeded():
    def flight(seed):
        v = make("px4", gps_noise_m=2.0, wind_speed=6.0, wind_from_deg=270, seed=seed)
        run(v, 1.5)
        upload(v, [local_item(v, 0, 0, 60)])
        v.arm()
        v.mission_start()
        run(v, 20.0)
        return v

    a, b, c = flight(1), flight(1), flight(2)
    assert a.pos == b.pos and a.reported_position() == b.reported_position()
    assert a.pos != c.pos
    lat, lon, *_ = a.reported_position()
    x, y = to_local(HOME[0], HOME[1], lat, lon)
    assert 0 < math.hypot(x - a.pos[0], y - a.pos[1]) < 12


def test_mission_items_drive_camera_gripper_and_jump():
    v = make("px4")
    run(v, 1.5)
    items = [
        local_item(v, 0, 0, 20),
        M.MissionItem(1, 2, M.IMAGE_START_CAPTURE, param3=1),
        M.MissionItem(2, 2, M.VIDEO_START_CAPTURE),
        M.MissionItem(3, 2, M.DO_GRIPPER, param1=1, param2=0),
        M.MissionItem(4, 2, M.DO_JUMP, param1=0, param2=1),
        M.MissionItem(5, 2, M.VIDEO_STOP_CAPTURE),
    ]
    upload(v, items)
    v.arm()
    v.mission_start()
    run(v, 60.0, until=lambda v: v.mission_state == MS_COMPLETE)
    assert v.camera.photos == 2 and not v.camera.video  # the jump flew the first leg twice


def test_set_mode_needs_position_and_mission():
    v = make("px4")
    assert v.set_mode(v.fl.mode("AUTO.MISSION"), "t") != ACCEPTED  # no estimate yet
    run(v, 1.5)
    assert v.set_mode(v.fl.mode("AUTO.MISSION"), "t") != ACCEPTED  # no mission
    assert v.mission_state != MS_ACTIVE and v.landed == ON_GROUND


# --------------------------------------------------------------------------- stored form (7.10)
NAN = float("nan")


def sent_mission() -> list[M.MissionItem]:
    """What an agent sends: frame 6 positions, frame 2 DO items, NaN yaw, a 2 m radius."""
    return [
        M.MissionItem(1, M.FRAME_GLOBAL_REL_INT, M.NAV_TAKEOFF, param4=NAN, x=473977420,
                      y=85455940, z=20.0),
        M.MissionItem(2, M.FRAME_GLOBAL_REL_INT, M.NAV_WAYPOINT, param1=3.0, param2=2.0,
                      param3=1.0, param4=NAN, x=473981000, y=85456000, z=20.0),
        M.MissionItem(3, M.FRAME_MISSION, M.DO_CHANGE_SPEED, param1=1.0, param2=8.0,
                      param3=-1.0),
        M.MissionItem(4, M.FRAME_MISSION, M.IMAGE_START_CAPTURE, param3=1.0),
        M.MissionItem(5, M.FRAME_GLOBAL_INT, M.NAV_WAYPOINT, x=473981000, y=85459000, z=508.0),
        M.MissionItem(6, M.FRAME_MISSION, M.NAV_RETURN_TO_LAUNCH),
    ]


def test_ardupilot_keeps_missions_canonically():
    held = [M.stored_form(it, ArduPilotFlavour().storage) for it in sent_mission()]
    assert [h.frame for h in held] == [3, 3, 0, 0, 0, 0]
    assert [h.param4 for h in held[:2]] == [0.0, 0.0]                # NaN yaw -> 0
    assert (held[1].param1, held[1].param2, held[1].param3) == (3.0, 0.0, 0.0)  # radius dropped
    assert (held[2].param1, held[2].param2, held[2].param3) == (1.0, 8.0, -1.0)
    assert held[3].param3 == 1.0
    for sent, kept in zip(sent_mission(), held, strict=False):
        assert (kept.seq, kept.command, kept.x, kept.y, kept.z) == \
            (sent.seq, sent.command, sent.x, sent.y, sent.z)
    assert all(M.stored_form(h, ArduPilotFlavour().storage) == h for h in held)  # idempotent


def test_px4_keeps_what_its_mission_storage_keeps():
    held = [M.stored_form(it, PX4Flavour().storage) for it in sent_mission()]
    assert [h.frame for h in held] == [6, 6, 2, 2, 5, 2]
    assert math.isnan(held[0].param4) and math.isnan(held[1].param4)
    assert (held[1].param1, held[1].param2, held[1].param3) == (3.0, 2.0, 0.0)  # pass radius
    assert held[2:4] == sent_mission()[2:4]  # MISSION-frame items verbatim


def test_ardupilot_refuses_nan_where_it_does_not_allow_it():
    policy = ArduPilotFlavour().storage
    ok = M.MissionItem(1, M.FRAME_GLOBAL_REL_INT, M.NAV_WAYPOINT, param4=NAN, x=1, y=1)
    assert M.check_nan(ok, policy) == M.ACCEPTED
    loiter = M.MissionItem(2, M.FRAME_GLOBAL_REL_INT, M.NAV_LOITER_TIME, param1=5, param4=NAN)
    assert M.check_nan(loiter, policy) == 9  # MAV_MISSION_INVALID_PARAM4
    speed = M.MissionItem(3, M.FRAME_MISSION, M.DO_CHANGE_SPEED, param2=float("inf"))
    assert M.check_nan(speed, policy) == 7
    assert M.check_nan(loiter, PX4Flavour().storage) == M.ACCEPTED


def test_ardupilot_vehicle_holds_the_stored_form_and_flies_its_own_radius():
    v = make("ardupilot", ekf_delay_s=0.5)
    run(v, 1.0)
    items = square(v, home0=True)
    items[2] = M.MissionItem(2, items[2].frame, 16, param2=30.0, param4=NAN, x=items[2].x,
                             y=items[2].y, z=items[2].z)
    upload(v, items)
    held = v.store.items(M.MISSION)
    assert held[2].param2 == 0.0 and held[2].frame == M.FRAME_GLOBAL_REL
    assert v._make_active(held[2]).radius == v.param("WPNAV_RADIUS") / 100.0


# --------------------------------------------------------------------------- reboot, faults
def test_reboot_keeps_the_plans_and_restarts_the_estimate():
    for flavour in ("px4", "ardupilot"):
        v = make(flavour, ekf_delay_s=1.0)
        run(v, 2.0)
        upload(v, square(v, home0=flavour == "ardupilot"))
        plan = list(v.store.items(M.MISSION))
        assert v.arm() == ACCEPTED
        assert v.reboot() != ACCEPTED  # not while armed
        v.disarm()
        assert v.reboot() == ACCEPTED
        assert v.since_boot == 0.0 and not v.ekf_ready and not v.home_set
        assert v.mode.name == v.fl.boot_mode and v.store.items(M.MISSION) == plan
        assert v.arm() != ACCEPTED  # the estimate starts again
        run(v, 1.1)
        assert v.ekf_ready and v.home_set and v.since_boot == pytest.approx(1.1, abs=0.03)


def test_link_faults_are_seeded_per_direction_with_silent_windows():
    a, b = LinkFaults(loss_pct=30, drops=((10.0, 5.0),), seed=4), LinkFaults(loss_pct=30, seed=4)
    ups = [a.passes(UP, 1.0) for _ in range(1000)]
    assert ups == [b.passes(UP, 1.0) for _ in range(1000)]
    assert 0.25 < ups.count(False) / 1000 < 0.35
    assert [a.passes(DOWN, 1.0) for _ in range(50)] != ups[:50]
    assert not any(a.passes(UP, t) for t in (10.0, 12.0, 14.99))
    assert LinkFaults(drops=((10.0, 5.0),)).passes(DOWN, 15.0)
    assert not LinkFaults().active and LinkFaults(latency_ms=5).delay_s == 0.005


def test_an_uplink_fade_begins_at_the_first_mission_upload_in_flight_and_spares_the_downlink():
    f = LinkFaults(uplink_drop_on_upload_s=25.0)
    assert f.active and f.passes(UP, 5.0)
    assert not f.mission_upload_begun(5.0, airborne=False)  # the mission uploaded on the ground
    assert f.passes(UP, 6.0)
    assert f.mission_upload_begun(10.0, airborne=True) and f.uplink_drop == (10.0, 25.0)
    assert not any(f.passes(UP, t) for t in (10.0, 20.0, 34.99)) and f.passes(UP, 35.0)
    assert all(f.passes(DOWN, t) for t in (10.0, 20.0, 34.99))  # telemetry still comes down
    assert not f.mission_upload_begun(40.0, airborne=True) and f.passes(UP, 41.0)  # once only
    assert not LinkFaults().mission_upload_begun(10.0, airborne=True)


# --------------------------------------------------------------------------- mission guidance
def _crosstrack(p: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    (ax, ay), (bx, by) = a, b
    length = math.hypot(bx - ax, by - ay)
    return abs((bx - ax) * (ay - p[1]) - (by - ay) * (ax - p[0])) / length


def test_after_a_sharp_turn_ardupilot_comes_back_to_the_planned_line():
    """A 110-degree turn at a waypoint, then a 200 m leg: ArduPilot (AC_WPNav's S-curve along the
    origin-destination line) flies the overshoot of the turn back onto the leg instead of carrying
    it to the far waypoint by flying straight at it from wherever the turn ended (~4 m off the
    line for 100 m)."""
    v = make("ardupilot", ekf_delay_s=0.5)
    run(v, 1.5)
    v.change_speed(8.0)
    corner, far = (0.0, 150.0), (-209.0, 210.0)
    points = [(0.0, 0.0, M.NAV_TAKEOFF), (*corner, M.NAV_WAYPOINT), (*far, M.NAV_WAYPOINT)]
    items = [local_item(v, 0, 0, 0, 0, frame=M.FRAME_GLOBAL_INT)]
    for e, n, c in points:
        items.append(local_item(v, len(items), e, n, alt=20.0, command=c))
    upload(v, items)
    v.params["AUTO_OPTIONS"][0] = 3  # arm in AUTO and take off without throttle
    assert v.mission_start() == ACCEPTED and v.arm() == ACCEPTED
    run(v, 200.0, until=lambda v: v.cur == len(items) - 1)
    worst = 0.0
    for _ in range(40 * 50):
        v.step(0.02)
        along = math.hypot(v.pos[0] - corner[0], v.pos[1] - corner[1])
        if 40.0 < along < 180.0:  # past the turn, short of the far waypoint
            worst = max(worst, _crosstrack((v.pos[0], v.pos[1]), corner, far))
    assert worst < 0.5, f"{worst:.2f} m off the planned line after the turn"


def test_px4_aims_at_the_line_only_while_turning():
    """PX4 (PositionSmoothing::_getCrossingPoint): turning (over 10 degrees between the velocity and
    the item) it heads for the point 5 m ahead on the leg; aligned, straight at the item."""
    v = make("px4")
    v.pos = [0.0, 100.0, 20.0]
    a = Active(1, M.NAV_WAYPOINT, (0.0, 200.0, 20.0), radius=2.0, origin=(0.0, 0.0))
    v.pos[0] = 3.0  # 3 m east of the leg
    v.vel = [4.0, 0.0, 0.0]  # flying east: turning
    aim = v._crossing_point(a)
    assert aim is not None and aim[0] == pytest.approx(0.0) and aim[1] == pytest.approx(104.0)
    v.vel = [0.0, 8.0, 0.0]  # flying north, within 10 degrees of the item: no line capture
    assert v._crossing_point(a) is None


# dynamic-0148 at 30x (issue 9): PX4 at 8 m/s, heading south-south-east, gets an in-flight plan
# whose first leg turns 65 degrees towards W5 and passes 5.5 m (the margin alone: the campaign's
# mission had a stop in another keep-out's band) from the corner of Z1.
Z1_0148 = ((526.23, 166.86), (529.42, 151.18), (568.62, 159.17), (565.43, 174.85))


def _fly_the_0148_turn(lead_in: bool) -> float:
    """How close the vehicle comes to Z1 flying the planner's in-flight plan towards W5."""
    import shapely

    from umca.agent.mission_io import load_domain
    from umca.modules.mission import GeoPoint, MissionSpec, NoFlyZone, VehicleLimits, Waypoint
    from umca.modules.planning import VehicleSituation, plan_mission

    at, heading = (559.844, 217.059), (0.35, -0.937)
    back = (at[0] - 250 * heading[0], at[1] - 250 * heading[1])
    ahead = (at[0] + 250 * heading[0], at[1] + 250 * heading[1])
    v = make("px4", ekf_delay_s=0.5)
    run(v, 1.5)
    v.change_speed(8.0)
    old = [local_item(v, k, e, n, alt=30.0, command=c)
           for k, (e, n, c) in enumerate([(0, 0, M.NAV_TAKEOFF), (*back, M.NAV_WAYPOINT), (*ahead, M.NAV_WAYPOINT)])]
    upload(v, old)
    assert v.arm() == ACCEPTED and v.mission_start() == ACCEPTED
    run(v, 400.0, until=lambda v: v.cur == 2 and (v.pos[0] - at[0]) * heading[0] + (v.pos[1] - at[1]) * heading[1] >= 0)
    spec = MissionSpec(origin=GeoPoint(*HOME), waypoints=(Waypoint("W5", (325.1, -44.0)),), cruise_altitude_m=30.0,
                       no_fly_zones=(NoFlyZone("Z1", Z1_0148),), vehicle=VehicleLimits(tracking_error_m=0.0))
    situation = VehicleSituation(position=(v.pos[0], v.pos[1]), airborne=True,
                                 velocity=(v.vel[0], v.vel[1]) if lead_in else (0.0, 0.0))
    plan = plan_mission(spec, load_domain(), situation)
    assert (plan.route.lead_in is not None) == lead_in
    new = [M.MissionItem(i.seq, i.frame, i.command, param1=i.param1, param2=i.param2, param3=i.param3,
                         param4=i.param4, x=i.x, y=i.y, z=i.z) for i in plan.flight.items]
    upload(v, new)
    assert v.set_current(next(k for k, i in enumerate(plan.flight.items) if i.is_navigation)) == ACCEPTED
    zone, closest = shapely.Polygon(Z1_0148), math.inf
    for _ in range(60 * 50):
        v.step(0.02)
        closest = min(closest, zone.distance(shapely.Point(v.pos[0], v.pos[1])))
    assert math.hypot(v.pos[0] - 325.1, v.pos[1] + 44.0) < 150  # well on the way to W5 by now
    return closest


def test_a_plan_made_at_cruise_speed_turns_at_its_lead_in_and_keeps_the_margin():
    assert _fly_the_0148_turn(lead_in=True) >= 5.0 - 1.0  # the campaign's incursion test: margin less 1 m
    # ...where turning at once, as the campaign flew it, swung into the margin (0.03 m from the zone)
    assert _fly_the_0148_turn(lead_in=False) < 5.0 - 1.0


# dynamic-0136 at 30x (issue 9): PX4 at 8 m/s flies north towards a corner of its plan beside Z1
# (then on up the zone's east side) when a priority change sends it on elsewhere; the upload takes
# ~7 s of vehicle time. A lead-in straight ahead ended short of where the vehicle had got to: it
# turned back for it, beside the zone (2.1 m from it, with a 5 m margin, after two more replans).
Z1_0136 = ((213.60, 123.91), (213.23, 139.93), (173.32, 139.00), (173.69, 122.99))
CORNER_0136, NORTH_0136, W5_0136 = (222.5, 119.5), (226.0, 150.0), (191.7, 221.3)


def _fly_the_0136_turn(along_path: bool) -> tuple[float, float, int]:
    """The vehicle's speed back along its way after the new plan is in (0: it never turns back),
    how close it comes to Z1, and the lead-in's item count. The new plan is in 7 s after it was
    made, the old one flown meanwhile (PX4 runs it until the new one is in), and resumed where
    mission control resumes it: at the lead-in item ahead of the vehicle if it has passed the
    first, else at the first (where the agent would replan from the vehicle's position)."""
    import shapely

    from umca.agent.mission_io import load_domain
    from umca.modules.mission import GeoPoint, MissionSpec, NoFlyZone, Waypoint
    from umca.modules.mission_control import first_leg
    from umca.modules.planning import VehicleSituation, plan_mission
    from umca.modules.state_estimation import VehicleState

    v = make("px4", ekf_delay_s=0.5)
    run(v, 1.5)
    v.change_speed(8.0)
    legs = [(0, 0, M.NAV_TAKEOFF), (260.0, 40.0, M.NAV_WAYPOINT), (*CORNER_0136, M.NAV_WAYPOINT),
            (*NORTH_0136, M.NAV_WAYPOINT), (*W5_0136, M.NAV_WAYPOINT)]
    upload(v, [local_item(v, k, e, n, alt=30.0, command=c) for k, (e, n, c) in enumerate(legs)])
    assert v.arm() == ACCEPTED and v.mission_start() == ACCEPTED
    run(v, 400.0, until=lambda v: v.cur == 2 and math.dist(v.pos[:2], CORNER_0136) <= 39.0)
    spec = MissionSpec(origin=GeoPoint(*HOME), waypoints=(Waypoint("T1", (150.0, 260.0)),), cruise_altitude_m=30.0,
                       safety_margin_m=5.0, no_fly_zones=(NoFlyZone("Z1", Z1_0136),))
    here = (v.pos[0], v.pos[1])
    situation = VehicleSituation(position=here, airborne=True, velocity=(v.vel[0], v.vel[1]), upload_travel_m=30.0,
                                 path_ahead=(CORNER_0136, NORTH_0136, W5_0136) if along_path else ())
    plan = plan_mission(spec, load_domain(), situation)
    assert plan.route.lead_in is not None
    lead = [here, *plan.route.lead_in_via, plan.route.lead_in]
    run(v, 7.0)  # the upload
    new = [M.MissionItem(i.seq, i.frame, i.command, param1=i.param1, param2=i.param2, param3=i.param3,
                         param4=i.param4, x=i.x, y=i.y, z=i.z) for i in plan.flight.items]
    upload(v, new)
    estimate = VehicleState(t_s=v.t, position=(v.pos[0], v.pos[1]), altitude_m=30.0, velocity=(v.vel[0], v.vel[1]),
                            climb_m_s=0.0, position_sigma_m=1.0, battery_fraction=0.9, battery_drain_per_s=0.0,
                            armed=True, in_air=True, mode="mission", mission_seq=None, position_stale=False,
                            battery_stale=False, link_stale=False)
    ahead = first_leg._lead_in_item_ahead(plan, estimate, set())  # what mission control resumes at
    resume = ahead if ahead is not None else next(k for k, i in enumerate(plan.flight.items) if i.is_navigation)
    assert v.set_current(resume) == ACCEPTED
    heading = (v.vel[0], v.vel[1])
    zone, closest, back, reached = shapely.Polygon(Z1_0136), math.inf, 0.0, math.inf
    for step in range(40 * 50):
        v.step(0.02)
        closest = min(closest, zone.distance(shapely.Point(v.pos[0], v.pos[1])))
        reached = min(reached, math.dist(v.pos[:2], (150.0, 260.0)))
        if step < 6 * 50:
            back = max(back, -(v.vel[0] * heading[0] + v.vel[1] * heading[1]) / math.hypot(*heading))
    assert reached < 2.0
    return back, closest, len(lead) - 1


def test_a_slow_upload_finds_the_vehicle_on_a_lead_in_along_the_flown_path():
    back, closest, items = _fly_the_0136_turn(along_path=True)
    assert items == 2  # by way of the corner the old plan turns at
    assert back == 0.0 and closest >= 5.0 - 1.0
    # ...where the vehicle passed a lead-in straight ahead during the upload and turned back for it
    # (the agent replans from there, after another plan and upload)
    back, closest, items = _fly_the_0136_turn(along_path=False)
    assert items == 1 and back > 2.0


# --- the simulator's own sockets never take a peer's port --------------------------------------


async def test_a_simulator_socket_given_the_gcs_port_by_the_kernel_is_rebound(monkeypatch) -> None:
    """The harness picks the peer ports free a moment before; the kernel may then give one to the
    simulator's own socket (seen in CI: the demo's agent heard no autopilot, the GCS link sending to
    the simulator's own API socket, which took it for the agent). Here the kernel's first pick is
    forced onto the GCS port (a real socket bound there): the agent must still hear heartbeats."""
    api_port, gcs_port = free_udp_port(), free_udp_port()
    loop = asyncio.get_running_loop()
    real = loop.create_datagram_endpoint
    calls = []

    async def kernel_picks_the_gcs_port_first(factory, local_addr=None, **kw):
        calls.append(local_addr)
        if len(calls) == 1:
            local_addr = (local_addr[0], gcs_port)
        return await real(factory, local_addr=local_addr, **kw)

    monkeypatch.setattr(loop, "create_datagram_endpoint", kernel_picks_the_gcs_port_first)
    agent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    agent.bind((LOOPBACK, api_port))
    agent.setblocking(False)
    server = SimServer(SimConfig(home=HOME, speedup=10.0), api_port, gcs_port)
    stop, ready = asyncio.Event(), asyncio.Event()
    task = asyncio.create_task(server.run(stop, ready))
    try:
        await asyncio.wait_for(ready.wait(), 5)
        ports = {link.transport.get_extra_info("sockname")[1] for link in server.links}
        assert gcs_port not in ports and api_port not in ports and len(calls) == 3
        await asyncio.sleep(2.5)  # heartbeats at 1 Hz: the agent hears them after the first too
        heard = []
        while True:
            try:
                heard.append(agent.recv(2048))
            except BlockingIOError:
                break
        assert len(heard) >= 2
        assert server.links[0].peer == (LOOPBACK, api_port)
    finally:
        stop.set()
        await task
        agent.close()
