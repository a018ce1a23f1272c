"""Can the vehicle fly this plan at all? Distance and flight time against range and energy.

A planner finds the best route to the goals; it does not ask whether the pack can carry the
vehicle that far. This check does, before anything is uploaded: the plan's flight time must fit
in what the battery has left above the reserve, at the drain USEM measures (or the pack's rated
endurance when nothing has been measured yet, whichever is the more cautious), and its distance
must stay within the vehicle's hard range cap, if one is set. The reason names the figures, so
an operator sees why a target on the far side of the map was refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from umca.modules.situation import BATTERY_RESERVE


@dataclass(frozen=True, slots=True)
class EnergyBudget:
    """What the vehicle can still fly.

    ``battery_fraction`` None means no battery report yet: a full pack is assumed, and the reason
    says so. ``drain_per_s`` is USEM's measured drain (0 = not measured); ``endurance_s`` the
    flight time of a full pack; ``max_range_m`` a hard cap on the distance of one plan.
    """

    battery_fraction: float | None
    drain_per_s: float
    endurance_s: float
    reserve_fraction: float = BATTERY_RESERVE
    max_range_m: float | None = None

    @property
    def effective_drain_per_s(self) -> float:
        rated = 1.0 / self.endurance_s if self.endurance_s > 0 else math.inf
        return max(self.drain_per_s, rated)

    @property
    def available_s(self) -> float:
        """Flight time left above the reserve."""
        fraction = 1.0 if self.battery_fraction is None else self.battery_fraction
        return max(0.0, fraction - self.reserve_fraction) / self.effective_drain_per_s


def infeasibility(distance_m: float, flight_time_s: float, budget: EnergyBudget) -> str | None:
    """None if a plan of ``distance_m`` and ``flight_time_s`` can be flown, else the reason."""
    problems = []
    if budget.max_range_m is not None and distance_m > budget.max_range_m:
        problems.append(f"the range limit is {_km(budget.max_range_m)} (max_range)")
    if flight_time_s > budget.available_s:
        problems.append(f"the battery allows {_duration(budget.available_s)} ({_battery(budget)})")
    if not problems:
        return None
    return (f"beyond the vehicle's reach: the plan needs {_km(distance_m)} and {_duration(flight_time_s)} "
            f"of flight, but " + " and ".join(problems))


def _battery(budget: EnergyBudget) -> str:
    charge = "full pack assumed (no battery report)" if budget.battery_fraction is None \
        else f"battery {budget.battery_fraction:.0%}"
    return (f"{charge}, drain {budget.effective_drain_per_s * 60:.1%}/min, "
            f"{budget.reserve_fraction:.0%} reserve")


def _km(metres: float) -> str:
    return f"{metres / 1000:.1f} km" if metres >= 1000 else f"{metres:.0f} m"


def _duration(seconds: float) -> str:
    minutes = int(seconds // 60)
    if minutes >= 60:
        return f"{minutes // 60} h {minutes % 60:02d} min"
    return f"{minutes} min {int(seconds % 60):02d} s"
