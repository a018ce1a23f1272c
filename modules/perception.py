"""EPM: the world model — the mission as it stands now, changed by operator events.

The world is immutable; :func:`apply_change` returns the next world and whether its geometry
changed (new or removed keep-outs: the obstacle graph must be rebuilt) or only its goals did
(targets, priorities: the graph is reused). Every change is checked with the mission-file rules,
so an event can never make the world inconsistent: a bad change raises and the world stays.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

from umca.modules.mission import Area, MissionSpec, NoFlyZone, Target
from umca.modules.mission_schema import MissionError, check_consistency


class TargetState(enum.StrEnum):
    PENDING = "pending"
    DONE = "done"
    DROPPED = "dropped"  # unreachable when last planned


@dataclass(frozen=True, slots=True)
class AddTarget:
    target: Target


@dataclass(frozen=True, slots=True)
class RemoveTarget:
    target_id: str


@dataclass(frozen=True, slots=True)
class AddArea:
    area: Area


@dataclass(frozen=True, slots=True)
class AddZone:
    zone: NoFlyZone


@dataclass(frozen=True, slots=True)
class RemoveZone:
    zone_id: str


@dataclass(frozen=True, slots=True)
class SetPriorities:
    priorities: Mapping[str, int]


Change = AddTarget | RemoveTarget | AddZone | RemoveZone | SetPriorities | AddArea


@dataclass(frozen=True, slots=True)
class World:
    spec: MissionSpec
    done: frozenset[str] = frozenset()  # waypoints passed and targets serviced
    dropped: Mapping[str, str] = field(default_factory=dict)  # target -> why it was left out
    version: int = 0

    def target_state(self, target_id: str) -> TargetState:
        if target_id in self.done:
            return TargetState.DONE
        if target_id in self.dropped:
            return TargetState.DROPPED
        return TargetState.PENDING

    def pending_targets(self) -> list[str]:
        return [t.id for t in self.spec.targets if t.id not in self.done]

    def pending_areas(self) -> list[str]:
        return [a for a in self.spec.area_ids() if a not in self.done]

    def waiting_home(self, note: str) -> dict[str, str]:
        """What the way home leaves out: every target and area not done (earlier reasons kept)."""
        return {**self.dropped, **{s: self.dropped.get(s, note) for s in (*self.pending_targets(),
                                                                             *self.pending_areas())}}

    def with_done(self, stops: frozenset[str]) -> World:
        new = self.done | stops
        return self if new == self.done else replace(self, done=new, version=self.version + 1)

    def with_dropped(self, dropped: Mapping[str, str]) -> World:
        return replace(self, dropped=dict(dropped), version=self.version + 1)


def apply_change(world: World, change: Change) -> tuple[World, bool]:
    """The world after ``change`` and whether keep-out geometry changed; raises MissionError."""
    spec = world.spec
    geometry = False
    if isinstance(change, AddTarget):
        spec = replace(spec, targets=(*spec.targets, change.target))
    elif isinstance(change, RemoveTarget):
        if change.target_id not in {t.id for t in spec.targets}:
            raise MissionError("target_id", f"no target {change.target_id!r} in the mission")
        if change.target_id in world.done:
            raise MissionError("target_id", f"target {change.target_id} is already serviced")
        kept = tuple(replace(t, after=tuple(a for a in t.after if a != change.target_id))
                     for t in spec.targets if t.id != change.target_id)
        spec = replace(spec, targets=kept)
    elif isinstance(change, AddZone):
        spec = replace(spec, no_fly_zones=(*spec.no_fly_zones, change.zone))
        geometry = True
    elif isinstance(change, RemoveZone):
        if change.zone_id not in {z.id for z in spec.no_fly_zones}:
            raise MissionError("zone_id", f"no no-fly zone {change.zone_id!r} in the mission")
        spec = replace(spec, no_fly_zones=tuple(z for z in spec.no_fly_zones if z.id != change.zone_id))
        geometry = True
    elif isinstance(change, SetPriorities):
        known = {t.id for t in spec.targets} | set(spec.area_ids())
        for target_id in change.priorities:
            if target_id not in known:
                raise MissionError(f"priorities.{target_id}", "no such target or area in the mission")
        spec = replace(spec, targets=tuple(
            replace(t, priority=change.priorities.get(t.id, t.priority)) for t in spec.targets),
            areas=tuple(replace(a, priority=change.priorities.get(a.id, a.priority)) for a in spec.areas))
    elif isinstance(change, AddArea):
        spec = replace(spec, areas=(*spec.areas, change.area))
    check_consistency(spec)
    dropped = {k: v for k, v in world.dropped.items() if k in {t.id for t in spec.targets} | set(spec.area_ids())}
    return World(spec, world.done, dropped, world.version + 1), geometry
