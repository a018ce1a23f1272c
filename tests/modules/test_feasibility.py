"""Feasibility before upload: a plan the pack cannot carry, or beyond the range cap, is named with its figures."""

from __future__ import annotations

import pytest
from chain_helpers import ORIGIN

from umca.modules.feasibility import EnergyBudget, infeasibility
from umca.modules.mission_schema import MissionError, parse_mission
from umca.modules.state_estimation import LINK_STALE_S, SETTLE_S, Freshness

FULL = EnergyBudget(battery_fraction=1.0, drain_per_s=0.0, endurance_s=1500.0)


def test_a_short_plan_is_flyable() -> None:
    assert infeasibility(2000.0, 400.0, FULL) is None


def test_the_other_side_of_the_earth_is_refused_with_the_figures() -> None:
    reason = infeasibility(87_000.0, 3 * 3600 + 120, EnergyBudget(0.76, 0.0, 1500.0))
    assert reason is not None
    assert "87.0 km" in reason and "3 h 02 min" in reason
    assert "battery 76%" in reason and "15% reserve" in reason


def test_the_reserve_is_kept() -> None:
    # 25 min pack, 15 % reserve: 21 min 15 s available.
    assert infeasibility(1000.0, 21 * 60 + 10, FULL) is None
    assert infeasibility(1000.0, 21 * 60 + 20, FULL) is not None


def test_the_measured_drain_counts_when_it_is_worse_than_rated() -> None:
    fast = EnergyBudget(battery_fraction=0.5, drain_per_s=0.01, endurance_s=1500.0)  # 1 %/s
    assert fast.available_s == pytest.approx(35.0)
    assert infeasibility(100.0, 40.0, fast) is not None
    slow = EnergyBudget(battery_fraction=0.5, drain_per_s=1e-6, endurance_s=1500.0)
    assert slow.available_s == pytest.approx(0.35 * 1500.0)  # never more optimistic than rated


def test_an_unknown_battery_is_taken_as_full_and_said_so() -> None:
    reason = infeasibility(1000.0, 3000.0, EnergyBudget(None, 0.0, 1500.0))
    assert reason is not None and "full pack assumed" in reason


def test_the_range_cap_is_hard() -> None:
    capped = EnergyBudget(1.0, 0.0, 1500.0, max_range_m=5000.0)
    assert infeasibility(4999.0, 60.0, capped) is None
    reason = infeasibility(5200.0, 60.0, capped)
    assert reason is not None and "range limit is 5.0 km" in reason and "battery" not in reason


def test_the_mission_file_sets_endurance_and_range() -> None:
    base = {"origin": ORIGIN, "waypoints": [{"id": "A", "at": [1, 2]}]}
    spec = parse_mission({**base, "vehicle": {"endurance": 900, "max_range": 4000}})
    assert spec.vehicle.endurance_s == 900.0 and spec.vehicle.max_range_m == 4000.0
    assert parse_mission(base).vehicle.max_range_m is None
    with pytest.raises(MissionError, match=r"vehicle\.max_range"):
        parse_mission({**base, "vehicle": {"max_range": -1}})


class TestFreshness:
    """Supervision judges only from fresh telemetry, and after a gap only from samples sent since."""

    def test_nothing_yet(self) -> None:
        assert Freshness().not_judgeable(0.0) == "no telemetry yet"

    def test_flowing_telemetry_may_be_judged(self) -> None:
        f = Freshness().observe(0.0, position=True).observe(0.2, progress=True)
        assert f.not_judgeable(0.5) is None

    def test_a_silent_link_is_stale(self) -> None:
        f = Freshness().observe(0.0, position=True, progress=True)
        reason = f.not_judgeable(LINK_STALE_S + 2.0)
        assert reason is not None and "stale" in reason

    def test_after_a_gap_it_waits_for_fresh_position_and_progress(self) -> None:
        f = Freshness().observe(0.0, position=True, progress=True)
        back = 20.0  # a 20 s outage
        f = f.observe(back, position=True)
        assert "mission progress" in (f.not_judgeable(back + 0.1) or "")
        f = f.observe(back + 0.3, progress=True)
        assert f.not_judgeable(back + 0.5) is not None  # not settled yet
        assert f.not_judgeable(back + SETTLE_S + 0.01) is None

    def test_samples_from_before_the_gap_do_not_count(self) -> None:
        f = Freshness().observe(0.0, position=True, progress=True).observe(10.0)
        reason = f.not_judgeable(10.0 + SETTLE_S + 0.5)
        assert reason is not None and "position" in reason and "mission progress" in reason
