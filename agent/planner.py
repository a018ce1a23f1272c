"""The planning chain as the agent runs it: each stage timed with a real clock.

The chain itself (:mod:`umca.modules.planning`) has no clock; this is where wall time is measured.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

from umca.modules.domain import Domain
from umca.modules.mission import MissionSpec
from umca.modules.path_planning import FreeSpace, StopGraph
from umca.modules.planning import Plan, VehicleSituation, plan_dropping_unreachable, plan_mission


@dataclass
class StageTimes:
    ms: dict[str, float] = field(default_factory=dict)

    @contextlib.contextmanager
    def stage(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.ms[name] = self.ms.get(name, 0.0) + (time.perf_counter() - t0) * 1e3

    @property
    def total_ms(self) -> float:
        return sum(self.ms.values())

    def as_dict(self) -> dict[str, float]:
        return dict(self.ms, total=self.total_ms)


ON_THE_GROUND = VehicleSituation()


def timed_plan(spec: MissionSpec, domain: Domain, situation: VehicleSituation = ON_THE_GROUND, *,
               space: FreeSpace | None = None, drop_unreachable: bool = False,
               ordering: str = "optimal", previous: StopGraph | None = None) -> tuple[Plan, StageTimes]:
    """Plan, and return the per-stage wall times in milliseconds (also when planning fails).
    ``previous``: the last plan's stop graph, whose rows a replan in the same ``space`` keeps."""
    times = StageTimes()
    planner = plan_dropping_unreachable if drop_unreachable else plan_mission
    try:
        plan = planner(spec, domain, situation, space=space, stage=times.stage, ordering=ordering, previous=previous)
    except Exception as exc:
        exc.stage_times = times  # type: ignore[attr-defined]
        raise
    return plan, times
