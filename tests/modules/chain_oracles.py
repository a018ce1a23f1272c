"""Independent oracles for the tests: brute-force ordering and precedence written from the brief."""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence

import numpy as np

from umca.modules.mission import MissionSpec


def brute_force(dist: np.ndarray, start: int, visits: Sequence[int], end: int | None,
                before: Mapping[int, set[int]]) -> float:
    """The shortest precedence-respecting tour, by enumerating every linear extension (with bound)."""
    best = math.inf
    visits = list(visits)

    def extend(current: int, done: set[int], length: float) -> None:
        nonlocal best
        if length >= best:
            return
        if len(done) == len(visits):
            best = min(best, length + (dist[current, end] if end is not None else 0.0))
            return
        for v in visits:
            if v not in done and before.get(v, set()) <= done:
                done.add(v)
                extend(v, done, length + dist[current, v])
                done.discard(v)

    extend(start, set(), 0.0)
    return best


def tour_length(dist: np.ndarray, start: int, order: Sequence[int], end: int | None) -> float:
    nodes = [start, *order, *([end] if end is not None else [])]
    return float(sum(dist[a, b] for a, b in itertools.pairwise(nodes)))


def order_violations(spec: MissionSpec, order: Sequence[str], done: frozenset[str] = frozenset()) -> list[str]:
    """Breaches of waypoint order, `after` and priority tiers in a visiting order (from the brief)."""
    pos = {s: k for k, s in enumerate(order)}
    out = []
    pending_wps = [w.id for w in spec.waypoints if w.id not in done]
    if [s for s in order if s in set(pending_wps)] != pending_wps:
        out.append("waypoints out of order")
    for t in spec.targets:
        if t.id in done:
            continue
        for a in t.after:
            if a not in done and pos[a] > pos[t.id]:
                out.append(f"{t.id} before {a} (after)")
        for u in spec.targets:
            if u.id not in done and u.priority > t.priority and pos[u.id] > pos[t.id]:
                out.append(f"{t.id} (priority {t.priority}) before {u.id} (priority {u.priority})")
    return out
