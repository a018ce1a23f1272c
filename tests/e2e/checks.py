"""Assertions on a finished flight's ground truth (the simulator's trace) and the agent's output."""

from __future__ import annotations

import math
from typing import Any

from .harness import Flight, local, of, progress, services_near

HOME = (0.0, 0.0)


def service_events(trace: list[dict[str, Any]], at: tuple[float, float], task: str,
                   radius_m: float = 4.0) -> list[dict[str, Any]]:
    """The trace events that service a target of ``task`` at ``at`` (within ``radius_m``)."""
    kind = {"photo": "photo", "video": "video", "drop": "drop", "inspect": "roi"}[task]
    return services_near(trace, at, radius_m, kinds=(kind,))


def first_service_t(trace: list[dict[str, Any]], target: dict[str, Any], radius_m: float = 4.0) -> float | None:
    hits = service_events(trace, tuple(target["at"]), target["task"], radius_m)
    return hits[0]["t"] if hits else None


def assert_no_breach(f: Flight) -> None:
    breaches = of(f.trace, "fence_breach")
    assert not breaches, f"the vehicle breached a fence: {breaches[:3]}"


def assert_completed_at_home(f: Flight, serviced: list[dict[str, Any]],
                             not_serviced: list[dict[str, Any]] = ()) -> None:
    """The mission completed: every target in ``serviced`` serviced exactly once at its position,
    none of ``not_serviced`` ever, one take-off, landed at home, status phase finished."""
    trace = f.trace
    assert len(of(trace, "takeoff_started")) == 1, of(trace, "takeoff_started")
    assert of(trace, "mission_complete"), "no mission_complete in the trace"
    landed = of(trace, "landed")
    assert landed, "the vehicle never landed"
    assert math.dist(local(landed[-1]), HOME) < 3.0, f"landed at {local(landed[-1])}, not home"
    for target in serviced:
        hits = service_events(trace, tuple(target["at"]), target["task"])
        assert len(hits) == 1, f"target {target['id']} ({target['task']} at {target['at']}) serviced " \
                               f"{len(hits)} times: {hits}"
    for target in not_serviced:
        hits = service_events(trace, tuple(target["at"]), target["task"], radius_m=10.0)
        assert not hits, f"target {target['id']} must not be serviced, but: {hits}"
    final = [s for s in f.statuses if s.get("state") == "online"][-1]
    assert progress(final).get("phase") == "finished", progress(final)
    assert_no_breach(f)
