"""USEM, EPM, SAM and TSM: the pure supervision modules."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from umca.modules.mission import GeoPoint, MissionSpec, NoFlyZone, Obstacle, Target, Waypoint
from umca.modules.mission_schema import MissionError
from umca.modules.perception import (
    AddTarget,
    AddZone,
    RemoveTarget,
    RemoveZone,
    SetPriorities,
    TargetState,
    World,
    apply_change,
)
from umca.modules.situation import Finding, assess
from umca.modules.state_estimation import StateEstimator
from umca.modules.task_supervision import Action, TaskSupervisor, decide, done_stops, expected_item_time_s
from umca.modules.trajectory import ItemRole, MissionItem

ORIGIN = GeoPoint(47.397742, 8.545594, 488.0)


def spec(**kw) -> MissionSpec:
    base = dict(origin=ORIGIN, waypoints=(Waypoint("W1", (100.0, 0.0)),),
                targets=(Target("T1", (100.0, 100.0), "photo"), Target("T2", (0.0, 100.0), "photo")),
                obstacles=(Obstacle("O1", ((40.0, 40.0), (60.0, 40.0), (60.0, 60.0), (40.0, 60.0))),))
    base.update(kw)
    return MissionSpec(**base)


# --- USEM -------------------------------------------------------------------------------------

def test_kalman_filter_beats_the_raw_gps_noise_and_finds_the_velocity() -> None:
    rng = np.random.default_rng(7)
    e = StateEstimator()
    errors_raw, errors_est = [], []
    for k in range(400):
        t = k * 0.2
        truth = (5.0 * t, -2.0 * t)
        noisy = (truth[0] + rng.normal(0, 2.0), truth[1] + rng.normal(0, 2.0))
        e = e.with_position(t, noisy, 30.0 + rng.normal(0, 1.0), sigma_m=2.0)
        e = e.with_velocity(t, 5.0 + rng.normal(0, 0.2), -2.0 + rng.normal(0, 0.2), 0.0)
        if k > 50:
            state = e.estimate(t)
            errors_raw.append(math.dist(noisy, truth))
            errors_est.append(math.dist(state.position, truth))
    assert np.mean(errors_est) < 0.6 * np.mean(errors_raw)
    state = e.estimate(80.0)
    assert state.velocity == pytest.approx((5.0, -2.0), abs=0.3)
    assert state.altitude_m == pytest.approx(30.0, abs=1.0)


def test_prediction_between_fixes_and_staleness() -> None:
    e = StateEstimator()
    for k in range(50):
        t = k * 0.1
        e = e.with_position(t, (10.0 * t, 0.0), 20.0, sigma_m=0.5).with_velocity(t, 10.0, 0.0, 0.0)
    ahead = e.estimate(5.9)
    assert ahead.position[0] == pytest.approx(59.0, abs=1.0)  # predicted, not the last fix
    assert not ahead.position_stale
    assert e.estimate(4.9 + 3.5).position_stale
    assert e.estimate(0.0).battery_stale  # never reported


def _airborne(t: float = 0.0) -> StateEstimator:
    return StateEstimator().with_status(t, armed=True, in_air=True)


def test_battery_drain_rate_is_estimated_without_bias() -> None:
    e = _airborne()
    for k in range(300):
        e = e.with_battery(k * 0.5, 1.0 - 0.001 * k * 0.5)
    assert e.battery_drain_per_s == pytest.approx(0.001, rel=0.05)
    assert e.estimate(150.0).battery_fraction == pytest.approx(1.0 - 0.001 * 149.5, abs=0.01)


@settings(max_examples=60, deadline=None)
@given(st.floats(0.0005, 0.01), st.floats(0.2, 5.0))
def test_battery_drain_rate_for_any_rate_and_sampling(rate: float, period: float) -> None:
    e = _airborne()
    for k in range(int(400 / period)):
        e = e.with_battery(k * period, max(0.0, 1.0 - rate * k * period))
        if 1.0 - rate * k * period < 0.05:
            break
    assert e.battery_drain_per_s == pytest.approx(rate, rel=0.15)


def test_the_take_off_sag_and_a_short_window_never_overrule_the_rated_endurance() -> None:
    """Issue 18: 4 s after take-off on PX4 SITL the agent extrapolated a few seconds of drain and
    went home. The sag of the first seconds is left out, and the measurement counts only after
    30 s of samples and 2 % of the pack; until then the rated drain (the plan's) stands."""
    e = _airborne()
    rated = 1 / 1200
    for k in range(21):  # a 15 % sag in 10 s, then a real pack's 5 %/min: 20 s of it
        t = k * 1.0
        e = e.with_battery(t, 1.0 - 0.015 * min(t, 10.0) - (max(t - 10.0, 0.0) * 0.05 / 60))
        state = e.estimate(t)
        assert state.drain_per_s(1200.0) == rated and state.drain_source(1200.0).startswith("rated")
    for k in range(21, 60):
        e = e.with_battery(float(k), 0.85 - (k - 10.0) * 0.05 / 60)
    state = e.estimate(59.0)
    assert state.battery_drain_measured_s >= 30.0
    assert state.drain_per_s(1200.0) == pytest.approx(0.05 / 60, rel=0.05)  # the sag is not in it
    assert state.drain_source(1200.0).startswith("measured over")


def test_px4_sitls_default_battery_is_measured_for_what_it_is_early_in_the_flight() -> None:
    # SIM_BAT_DRAIN 60 s: 100 -> 50 % in a minute (PX4 SITL's battery_simulator), sampled at 1 Hz.
    e = _airborne()
    for k in range(45):
        e = e.with_battery(float(k), max(0.5, 1.0 - 0.5 * k / 60))
    state = e.estimate(44.0)
    assert state.battery_drain_measured_s > 0 and state.drain_per_s(1500.0) == pytest.approx(0.5 / 60, rel=0.05)


def test_a_new_take_off_measures_afresh_and_the_ground_never_counts() -> None:
    e = StateEstimator()
    for k in range(100):  # on the ground: nothing is measured
        e = e.with_battery(float(k), 1.0 - 0.001 * k)
    assert e.estimate(99.0).battery_drain_measured_s == 0.0
    e = e.with_status(100.0, in_air=True)
    for k in range(100, 200):
        e = e.with_battery(float(k), 0.9 - 0.001 * (k - 100))
    assert e.estimate(199.0).battery_drain_measured_s > 0
    e = e.with_status(200.0, in_air=False).with_status(210.0, in_air=True)
    assert e.estimate(211.0).battery_drain_measured_s == 0.0


# --- EPM --------------------------------------------------------------------------------------

def test_world_changes_and_what_they_invalidate() -> None:
    world = World(spec())
    world, geometry = apply_change(world, AddTarget(Target("T3", (150.0, 50.0), "photo")))
    assert not geometry and world.target_state("T3") is TargetState.PENDING
    world, geometry = apply_change(world, AddZone(NoFlyZone("Z1", ((0, 200), (10, 200), (10, 210), (0, 210)))))
    assert geometry and [z.id for z in world.spec.no_fly_zones] == ["Z1"]
    world, _ = apply_change(world, SetPriorities({"T2": 5}))
    assert world.spec.target("T2").priority == 5 and world.spec.target("T1").priority == 0
    world, geometry = apply_change(world, RemoveZone("Z1"))
    assert geometry and world.spec.no_fly_zones == ()
    world, _ = apply_change(world, RemoveTarget("T3"))
    assert [t.id for t in world.spec.targets] == ["T1", "T2"]
    assert world.version == 5


@pytest.mark.parametrize(("change", "message"), [
    (AddTarget(Target("T1", (5.0, 5.0), "photo")), "duplicate id 'T1'"),
    (AddTarget(Target("T9", (50.0, 50.0), "photo")), "inside obstacle O1"),
    (AddTarget(Target("T9", (5.0, 5.0), "photo", after=("nope",))), "unknown waypoint or target id 'nope'"),
    (RemoveTarget("T9"), "no target 'T9'"),
    (RemoveZone("Z9"), "no no-fly zone 'Z9'"),
    (SetPriorities({"T9": 1}), "priorities.T9"),
])
def test_bad_changes_raise_and_leave_the_world(change, message: str) -> None:
    world = World(spec())
    with pytest.raises(MissionError, match=message):
        apply_change(world, change)
    assert world.version == 0 and len(world.spec.targets) == 2


def test_a_serviced_target_cannot_be_removed() -> None:
    world = World(spec()).with_done(frozenset({"T1"}))
    with pytest.raises(MissionError, match="already serviced"):
        apply_change(world, RemoveTarget("T1"))


# --- SAM --------------------------------------------------------------------------------------

ZONE = NoFlyZone("Z9", ((140.0, -20.0), (160.0, -20.0), (160.0, 20.0), (140.0, 20.0)))


def test_a_new_zone_across_the_route_ahead_blocks_it() -> None:
    s = spec(no_fly_zones=(ZONE,))
    found = assess(s, position=(100.0, 0.0), remaining_path=[(200.0, 0.0), (0.0, 0.0)], remaining_m=300,
                   battery_fraction=0.9, drain_per_s=0.0001, telemetry_stale=False, planned_around={"O1"})
    assert found.has(Finding.LEG_BLOCKED) and not found.has(Finding.INSIDE_ZONE)
    # A keep-out the plan was built around does not "block" it (its legs were validated).
    again = assess(s, position=(100.0, 0.0), remaining_path=[(200.0, 0.0)], remaining_m=100,
                   battery_fraction=0.9, drain_per_s=0.0001, telemetry_stale=False, planned_around={"O1", "Z9"})
    assert not again.has(Finding.LEG_BLOCKED)


def test_inside_a_zone_unless_already_escaping() -> None:
    s = spec(no_fly_zones=(ZONE,))
    inside = assess(s, position=(150.0, 0.0), remaining_path=[(170.0, 0.0)], remaining_m=50, battery_fraction=None,
                    drain_per_s=0.0, telemetry_stale=False)
    assert inside.has(Finding.INSIDE_ZONE)
    leaving = assess(s, position=(150.0, 0.0), remaining_path=[(170.0, 0.0)], remaining_m=50, battery_fraction=None,
                     drain_per_s=0.0, telemetry_stale=False, escaping=["Z9"])
    assert leaving.nominal


def test_battery_for_the_rest_of_the_route_plus_reserve() -> None:
    s = spec(cruise_speed_m_s=10.0)
    # 2000 m at 10 m/s = 200 s at 0.2%/s = 40%, plus the 15% reserve = 55%.
    low = assess(s, position=(0.0, 0.0), remaining_path=[(0.0, 10.0)], remaining_m=2000, battery_fraction=0.5,
                 drain_per_s=0.002, telemetry_stale=False)
    ok = assess(s, position=(0.0, 0.0), remaining_path=[(0.0, 10.0)], remaining_m=2000, battery_fraction=0.6,
                drain_per_s=0.002, telemetry_stale=False)
    assert low.has(Finding.BATTERY_LOW) and not ok.has(Finding.BATTERY_LOW)


def test_deviation_from_the_current_leg_and_stale_telemetry() -> None:
    s = spec()
    off = assess(s, position=(50.0, 40.0), remaining_path=[(100.0, 0.0)], remaining_m=100, battery_fraction=None,
                 drain_per_s=0.0, telemetry_stale=True, leg_from=(0.0, 0.0))
    assert off.has(Finding.OFF_ROUTE) and off.has(Finding.STALE)
    on = assess(s, position=(50.0, 3.0), remaining_path=[(100.0, 0.0)], remaining_m=100, battery_fraction=None,
                drain_per_s=0.0, telemetry_stale=False, leg_from=(0.0, 0.0))
    assert on.nominal


# --- TSM --------------------------------------------------------------------------------------

def _items() -> list[MissionItem]:
    tags = ["takeoff", "speed", "corner:W1", "stop:W1", "stop:T1", "task:T1", "stop:T2", "task:T2", "home",
            "task:finish"]
    commands = [22, 178, 16, 16, 16, 2000, 16, 2000, 16, 20]
    typed = [(ItemRole(t.partition(":")[0]), t.partition(":")[2]) for t in tags]
    return [MissionItem(k, 6, c, role=r, subject=sub)
            for k, (c, (r, sub)) in enumerate(zip(commands, typed, strict=True))]


def test_stops_are_done_once_the_vehicle_moved_past_their_items() -> None:
    items = _items()
    assert done_stops(items, 3, finished=False) == frozenset()
    assert done_stops(items, 4, finished=False) == {"W1"}
    assert done_stops(items, 5, finished=False) == {"W1"}  # the photo is not taken yet
    assert done_stops(items, 6, finished=False) == {"W1", "T1"}
    assert done_stops(items, None, finished=True) == {"W1", "T1", "T2"}


def test_stall_detection_and_the_decision_order() -> None:
    sup = TaskSupervisor().observe(0.0, 3)
    expected = expected_item_time_s(_items(), 3, leg_length_m=100.0, speed_m_s=10.0)
    assert expected == pytest.approx(10.0)
    assert not sup.stalled(50.0, expected)
    assert sup.stalled(61.0, expected)
    s = spec(no_fly_zones=(ZONE,))
    nominal = assess(s, position=None, remaining_path=[], remaining_m=0, battery_fraction=None, drain_per_s=0,
                     telemetry_stale=False)
    assert decide(nominal, stalled=True, stalls_so_far=0, finished=False).action is Action.REPLAN
    assert decide(nominal, stalled=True, stalls_so_far=2, finished=False).action is Action.HOLD
    both = assess(s, position=(150.0, 0.0), remaining_path=[(170.0, 0.0)], remaining_m=5000, battery_fraction=0.2,
                  drain_per_s=0.01, telemetry_stale=False)
    assert decide(both, stalled=False, stalls_so_far=0, finished=False).action is Action.RETURN  # battery first
    inside = assess(s, position=(150.0, 0.0), remaining_path=[(170.0, 0.0)], remaining_m=50, battery_fraction=None,
                    drain_per_s=0, telemetry_stale=False)
    assert decide(inside, stalled=False, stalls_so_far=0, finished=False).action is Action.REPLAN
    assert decide(inside, stalled=False, stalls_so_far=0, finished=True).action is Action.CONTINUE
