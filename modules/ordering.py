"""PPM phase 1: the visiting order of the stops, under precedence constraints.

Exact for the paper's sizes: a Held-Karp dynamic programme over subsets, vectorised with numpy
over all subsets of one size at a time, where a stop may join a subset only once all the stops
that must precede it (waypoint order, ``after``, priority tiers) are in it.

Near-optimal for large missions: nearest-feasible construction, then best-improvement 2-opt and
Or-opt (vectorised gain matrices; every applied move keeps the precedence constraints), then a
fixed number of seeded perturbation rounds (iterated local search). Bounded by iteration counts,
not by a clock, so a given input always gives the same order.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

EXACT_LIMIT = 13  # stops; 2^13 subsets x 13 ends is a few milliseconds

ORDERINGS = ("optimal", "distance")
"""``optimal``: the shortest order (exact or local search); ``distance``: the paper's PPM phase 1,
always the nearest stop whose predecessors are done (a baseline for the evaluation)."""


@dataclass(frozen=True, slots=True)
class Ordering:
    """The visiting order (indices into the distance matrix) and its length."""

    order: tuple[int, ...]
    length_m: float
    exact: bool


class OrderingInfeasible(ValueError):
    """The precedence constraints admit no order, or some stop cannot be reached."""


def route_length(dist: np.ndarray, start: int, order: Sequence[int], end: int | None) -> float:
    nodes = [start, *order] + ([end] if end is not None else [])
    return float(sum(dist[a, b] for a, b in itertools.pairwise(nodes)))


def order_stops(dist: np.ndarray, start: int, visits: Sequence[int], end: int | None,
                before: dict[int, set[int]] | None = None, *, exact_limit: int = EXACT_LIMIT,
                seed: int = 0, perturbation_rounds: int | None = None, method: str = "optimal") -> Ordering:
    """Order ``visits`` from ``start`` (to ``end`` if given) minimising total ``dist``.

    ``before[v]`` holds the visits that must come before ``v``. ``method="distance"`` sorts by
    distance instead (nearest feasible stop first, no improvement): the paper's phase 1 alone.
    """
    if method not in ORDERINGS:
        raise ValueError(f"unknown ordering {method!r} (expected one of {', '.join(ORDERINGS)})")
    visits = list(visits)
    before = before or {}
    if not visits:
        return Ordering((), route_length(dist, start, (), end), True)
    index = {v: k for k, v in enumerate(visits)}
    pred = np.zeros(len(visits), dtype=np.int64)
    pred_pairs = []
    for v, prerequisites in before.items():
        if v not in index:
            continue
        for p in prerequisites:
            if p in index:
                pred[index[v]] |= 1 << index[p] if len(visits) < 63 else 0
                pred_pairs.append((index[p], index[v]))
    # Local matrix: 0..n-1 visits, n start, n+1 end (a free end costs nothing).
    nodes = [*visits, start, end if end is not None else start]
    local = dist[np.ix_(nodes, nodes)].astype(np.float64)
    n = len(visits)
    if end is None:
        local[:, n + 1] = 0.0
        local[n + 1, :] = 0.0
    reachable = np.isfinite(local[n, :n])
    if not reachable.all():
        raise OrderingInfeasible("unreachable stops: " + ", ".join(str(visits[k]) for k in np.flatnonzero(~reachable)))
    if method == "distance":
        pred_sets: list[set[int]] = [set() for _ in range(n)]
        for p, v in pred_pairs:
            pred_sets[v].add(p)
        order = [int(v) for v in _construct(local, pred_sets)]
        exact = False
    elif n <= exact_limit:
        order = _held_karp(local, pred)
        exact = True
    else:
        rounds = perturbation_rounds if perturbation_rounds is not None else min(60, 4 * n)
        order = _local_search(local, pred_pairs, seed, rounds)
        exact = False
    chosen = tuple(visits[k] for k in order)
    return Ordering(chosen, route_length(dist, start, chosen, end), exact)


def _distinct(values: np.ndarray) -> np.ndarray:
    """``np.unique`` of a 1-D array without its first-call import of numpy.ma (~10 ms of a command's start)."""
    ordered = np.sort(values)
    return ordered[np.concatenate(([True], ordered[1:] != ordered[:-1]))] if len(ordered) else ordered


def _held_karp(local: np.ndarray, pred: np.ndarray) -> list[int]:
    """Exact order by dynamic programming over the subsets that the precedence admits.

    Layer by layer (subset size k), only the subsets reached from the previous layer are
    expanded; with a waypoint chain that is a small fraction of all 2^n subsets. The order is
    recovered by recomputing each step's minimum (the same float sums as the forward pass), so
    no parent table is kept.
    """
    n = len(pred)
    start, end = n, n + 1
    dv = local[:n, :n]
    size = 1 << n
    dp = np.full((size, n), np.inf)
    bits = 1 << np.arange(n, dtype=np.int64)
    first = np.flatnonzero((pred == 0) & np.isfinite(local[start, :n]))
    dp[bits[first], first] = local[start, first]
    layer = bits[first]
    for _ in range(1, n):
        if len(layer) == 0:
            break
        vals = dp[layer]  # (m, n): best cost of visiting `layer`, ending at i
        best = (vals[:, :, None] + dv[None, :, :]).min(axis=1)  # (m, j)
        free = (layer[:, None] & bits[None, :]) == 0
        ready = (layer[:, None] & pred[None, :]) == pred[None, :]
        rows, js = np.nonzero(free & ready & np.isfinite(best))
        new_masks = layer[rows] | bits[js]
        dp[new_masks, js] = best[rows, js]
        layer = _distinct(new_masks)
    final = dp[size - 1] + local[:n, end]
    last = int(np.argmin(final))
    if not np.isfinite(final[last]):
        raise OrderingInfeasible("the precedence constraints admit no visiting order")
    order = [last]
    mask = size - 1
    while mask != 1 << order[-1]:
        j = order[-1]
        mask ^= 1 << j
        order.append(int(np.argmin(dp[mask] + dv[:, j])))
    order.reverse()
    return order


def _feasible(order: np.ndarray, pred_from: np.ndarray, pred_to: np.ndarray) -> bool:
    if len(pred_from) == 0:
        return True
    pos = np.empty(len(order), dtype=np.int64)
    pos[order] = np.arange(len(order))
    return bool(np.all(pos[pred_from] < pos[pred_to]))


def _construct(local: np.ndarray, pred_sets: list[set[int]]) -> np.ndarray:
    n = len(pred_sets)
    done: set[int] = set()
    order = []
    current = n  # start
    remaining = set(range(n))
    while remaining:
        ready = [v for v in remaining if pred_sets[v] <= done]
        if not ready:
            raise OrderingInfeasible("the precedence constraints admit no visiting order")
        nxt = min(ready, key=lambda v: (local[current, v], v))
        order.append(nxt)
        done.add(nxt)
        remaining.discard(nxt)
        current = nxt
    return np.array(order, dtype=np.int64)


def _tour_cost(local: np.ndarray, order: np.ndarray) -> float:
    n = len(order)
    full = np.concatenate([[n], order, [n + 1]])
    return float(local[full[:-1], full[1:]].sum())


def _improve(local: np.ndarray, order: np.ndarray, pf: np.ndarray, pt: np.ndarray) -> np.ndarray:
    """Best-improvement 2-opt and Or-opt until neither finds a feasible improving move."""
    n = len(order)
    # An area is left from another point than it is entered at (its last pass's end): its costs
    # are not symmetric, and a reversed part's cost must be counted, not assumed.
    # (Shortest-path rows solved from each end differ in the last bits: symmetric within rounding.)
    symmetric = bool(np.allclose(local, local.T, rtol=1e-9, atol=1e-6))
    while True:
        full = np.concatenate([[n], order, [n + 1]])
        moved = _two_opt_step(local, full, pf, pt, symmetric)
        if moved is None:
            moved = _or_opt_step(local, full, pf, pt, symmetric)
        if moved is None:
            return order
        order = moved


def _apply_first_feasible(candidates: list[tuple[float, np.ndarray]], pf: np.ndarray,
                          pt: np.ndarray) -> np.ndarray | None:
    for _, order in candidates:
        if _feasible(order, pf, pt):
            return order
    return None


@functools.lru_cache(maxsize=64)
def _two_opt_pairs(m: int) -> tuple[np.ndarray, np.ndarray]:
    """The position pairs (i, j), 1 <= i < j <= m - 2, a 2-opt move reverses (the same for every
    step of one tour length: made once, not at every step)."""
    i, j = np.triu_indices(m - 1, k=1)
    keep = i >= 1
    return i[keep], j[keep]


@functools.lru_cache(maxsize=192)
def _or_opt_grid(m: int, length: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For segments of ``length`` in a tour of ``m`` positions: their starts, and for every (start,
    insertion point) pair the start's index, the point, and whether the point lies outside it."""
    starts = np.arange(1, m - 1 - length + 1)
    ks = np.arange(0, m - 1)
    s_idx, k_idx = np.meshgrid(np.arange(len(starts)), ks, indexing="ij")
    s_pos = starts[s_idx]
    outside = (k_idx < s_pos - 1) | (k_idx >= s_pos + length)
    return starts, s_idx, k_idx, outside


def _two_opt_step(local: np.ndarray, full: np.ndarray, pf: np.ndarray, pt: np.ndarray,
                  symmetric: bool = True) -> np.ndarray | None:
    m = len(full)  # positions 1..m-2 are visits
    i, j = _two_opt_pairs(m)
    a, b, c, d = full[i - 1], full[i], full[j], full[j + 1]
    delta = local[a, c] + local[b, d] - local[a, b] - local[c, d]
    # The reversed part is traversed backwards: the delta holds for symmetric costs; otherwise
    # each candidate's tour is costed in full.
    improving = np.flatnonzero(delta < -1e-7)
    if len(improving) == 0:
        return None
    candidates = []
    now = 0.0 if symmetric else _tour_cost(local, full[1:-1])
    for k in improving[np.argsort(delta[improving])][:24]:
        new = full.copy()
        new[i[k]:j[k] + 1] = new[i[k]:j[k] + 1][::-1]
        if symmetric or _tour_cost(local, new[1:-1]) < now - 1e-7:
            candidates.append((float(delta[k]), new[1:-1]))
    return _apply_first_feasible(candidates, pf, pt)


def _or_opt_step(local: np.ndarray, full: np.ndarray, pf: np.ndarray, pt: np.ndarray,
                 symmetric: bool = True) -> np.ndarray | None:
    m = len(full)
    candidates: list[tuple[float, np.ndarray]] = []
    for length in (1, 2, 3):
        if m - 1 - length < 1:
            continue
        starts, s_idx, k_idx, outside = _or_opt_grid(m, length)
        seg_first, seg_last = full[starts], full[starts + length - 1]
        before, after = full[starts - 1], full[starts + length]
        removal = local[before, seg_first] + local[seg_last, after] - local[before, after]
        u, v = full[k_idx], full[k_idx + 1]
        f, last = seg_first[s_idx], seg_last[s_idx]
        insert = local[u, f] + local[last, v] - local[u, v]
        insert_rev = local[u, last] + local[f, v] - local[u, v]
        for reverse, cost in ((False, insert), (True, insert_rev)):
            delta = np.where(outside, cost - removal[s_idx], np.inf)
            flat = np.flatnonzero(delta < -1e-7)
            for k in flat[np.argsort(delta.ravel()[flat])][:8]:
                si, kk = np.unravel_index(k, delta.shape)
                p = starts[si]
                segment = full[p:p + length]
                if reverse:
                    segment = segment[::-1]
                rest = np.concatenate([full[:p], full[p + length:]])
                insert_at = kk + 1 if kk < p else kk + 1 - length
                new = np.concatenate([rest[:insert_at], segment, rest[insert_at:]])
                candidates.append((float(delta[si, kk]), new[1:-1]))
    if not symmetric:  # a reversed segment's inside is costed, not assumed (see _improve)
        now = _tour_cost(local, full[1:-1])
        candidates = [c for c in candidates if _tour_cost(local, c[1]) < now - 1e-7]
    if not candidates:
        return None
    candidates.sort(key=lambda c: c[0])
    return _apply_first_feasible(candidates, pf, pt)


def _local_search(local: np.ndarray, pred_pairs: list[tuple[int, int]], seed: int, rounds: int) -> list[int]:
    n = len(local) - 2
    pred_sets: list[set[int]] = [set() for _ in range(n)]
    for p, v in pred_pairs:
        pred_sets[v].add(p)
    pf = np.array([p for p, _ in pred_pairs], dtype=np.int64)
    pt = np.array([v for _, v in pred_pairs], dtype=np.int64)
    best = _improve(local, _construct(local, pred_sets), pf, pt)
    best_cost = _tour_cost(local, best)
    rng = np.random.default_rng(seed)
    for _ in range(rounds):
        trial = _perturb(best, rng)
        if not _feasible(trial, pf, pt):
            continue
        trial = _improve(local, trial, pf, pt)
        cost = _tour_cost(local, trial)
        if cost < best_cost - 1e-7:
            best, best_cost = trial, cost
    return [int(v) for v in best]


def _perturb(order: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A double-bridge kick: cut into four parts and reconnect them as A C B D."""
    n = len(order)
    if n < 8:
        return order[rng.permutation(n)] if n > 1 else order
    cuts = np.sort(rng.choice(np.arange(1, n), size=3, replace=False))
    a, b, c, d = np.split(order, cuts)
    return np.concatenate([a, c, b, d])
