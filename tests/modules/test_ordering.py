"""Ordering: Held-Karp is exact against brute force under precedence; local search keeps precedence."""

from __future__ import annotations

import numpy as np
import pytest
from chain_oracles import brute_force, tour_length
from hypothesis import given, settings
from hypothesis import strategies as st

from umca.modules.ordering import OrderingInfeasible, order_stops


@st.composite
def instances(draw, max_visits: int = 8):
    n = draw(st.integers(1, max_visits))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 1000, (n + 2, 2))
    dist = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
    if draw(st.booleans()):  # obstacle-like detours: a metric, no longer Euclidean
        dist = dist * rng.uniform(1.0, 1.6, dist.shape)
        dist = np.minimum(dist, dist.T)
        for k in range(len(dist)):  # restore the triangle inequality (shortest-path closure)
            dist = np.minimum(dist, dist[:, [k]] + dist[[k], :])
    visits = list(range(1, n + 1))
    rank = rng.permutation(visits)  # a hidden topological order makes any edge set acyclic
    density = draw(st.sampled_from([0.0, 0.15, 0.4]))
    before: dict[int, set[int]] = {v: set() for v in visits}
    for i, a in enumerate(rank):
        for b in rank[i + 1:]:
            if rng.random() < density:
                before[int(b)].add(int(a))
    end = n + 1 if draw(st.booleans()) else None
    return dist, visits, end, before


def respects(order, before) -> bool:
    pos = {v: k for k, v in enumerate(order)}
    return all(pos[p] < pos[v] for v, ps in before.items() for p in ps)


@settings(max_examples=400, deadline=None)
@given(instances())
def test_held_karp_equals_brute_force(instance) -> None:
    dist, visits, end, before = instance
    result = order_stops(dist, 0, visits, end, before)
    assert result.exact
    assert sorted(result.order) == visits
    assert respects(result.order, before)
    assert result.length_m == pytest.approx(tour_length(dist, 0, result.order, end), rel=1e-9)
    assert result.length_m == pytest.approx(brute_force(dist, 0, visits, end, before), rel=1e-9, abs=1e-6)


@settings(max_examples=150, deadline=None)
@given(instances(max_visits=8))
def test_local_search_keeps_precedence_and_is_never_better_than_optimal(instance) -> None:
    dist, visits, end, before = instance
    result = order_stops(dist, 0, visits, end, before, exact_limit=0, seed=3)
    assert not result.exact
    assert sorted(result.order) == visits and respects(result.order, before)
    optimum = brute_force(dist, 0, visits, end, before)
    assert optimum - 1e-6 <= result.length_m <= 1.25 * optimum + 1e-6


def test_local_search_on_a_large_instance_is_deterministic_and_feasible() -> None:
    rng = np.random.default_rng(7)
    pts = rng.uniform(0, 2000, (102, 2))
    dist = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
    visits = list(range(1, 101))
    before = {v: {v - 1} for v in range(2, 21)}  # a chain of 20 "waypoints"
    before.update({v: {5} for v in range(60, 70)})
    a = order_stops(dist, 0, visits, 101, before, seed=1)
    b = order_stops(dist, 0, visits, 101, before, seed=1)
    assert a == b and not a.exact
    assert sorted(a.order) == visits and respects(a.order, before)
    nearest_neighbour = order_stops(dist, 0, visits, 101, before, perturbation_rounds=0)
    assert a.length_m <= nearest_neighbour.length_m


def test_the_limit_between_exact_and_local_search() -> None:
    rng = np.random.default_rng(2)
    pts = rng.uniform(0, 100, (16, 2))
    dist = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
    assert order_stops(dist, 0, list(range(1, 14)), None).exact
    assert not order_stops(dist, 0, list(range(1, 15)), None).exact


def test_a_line_is_flown_in_order() -> None:
    xs = np.array([0.0, 30.0, 10.0, 20.0, 40.0])
    dist = np.abs(xs[:, None] - xs[None, :])
    assert order_stops(dist, 0, [1, 2, 3, 4], None).order == (2, 3, 1, 4)
    # with 1 (x=30) before 2 (x=10): out to 40 first, then back through 30 to 10 (70 m, not 80)
    constrained = order_stops(dist, 0, [1, 2, 3, 4], None, {2: {1}})
    assert constrained.order == (3, 4, 1, 2) and constrained.length_m == 70.0


def test_empty_and_infeasible() -> None:
    dist = np.array([[0.0, 1.0, 2.0], [1.0, 0.0, 1.0], [2.0, 1.0, 0.0]])
    assert order_stops(dist, 0, [], 2).length_m == 2.0
    with pytest.raises(OrderingInfeasible, match="no visiting order"):
        order_stops(dist, 0, [1, 2], None, {1: {2}, 2: {1}})
    with pytest.raises(OrderingInfeasible, match="no visiting order"):
        order_stops(dist, 0, [1, 2], None, {1: {2}, 2: {1}}, exact_limit=0)
    cut = dist.copy()
    cut[0, 2] = cut[2, 0] = cut[1, 2] = cut[2, 1] = np.inf
    with pytest.raises(OrderingInfeasible, match="unreachable stops: 2"):
        order_stops(cut, 0, [1, 2], None)


def test_distance_sorting_is_nearest_feasible_first_and_never_better_than_optimal() -> None:
    # start 0 at x=0; stops 1 (x=1), 2 (x=-1.5), 3 (x=3): nearest first goes 1, 2, 3 (1 + 2.5 + 4.5 = 8),
    # the optimum 2, 1, 3 (1.5 + 2.5 + 2 = 6); stop 3 must come after stop 2 either way.
    xs = np.array([0.0, 1.0, -1.5, 3.0])
    dist = np.abs(xs[:, None] - xs[None, :])
    nearest = order_stops(dist, 0, [1, 2, 3], None, {3: {2}}, method="distance")
    best = order_stops(dist, 0, [1, 2, 3], None, {3: {2}})
    assert nearest.order == (1, 2, 3) and nearest.length_m == pytest.approx(8.0) and not nearest.exact
    assert best.order == (2, 1, 3) and best.length_m == pytest.approx(6.0)
    with pytest.raises(ValueError, match="unknown ordering"):
        order_stops(dist, 0, [1], None, method="random")


def _area_like(n: int, seed: int) -> tuple[np.ndarray, list[int]]:
    """Visits entered at one point and left at another (areas): the leaving row is another point's."""
    rng = np.random.default_rng(seed)
    entry, leave = rng.uniform(0, 1000, (n + 2, 2)), rng.uniform(0, 1000, (n + 2, 2))
    leave[0] = entry[0]
    dist = np.hypot(*(leave[:, None, :] - entry[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(dist, 0.0)
    return dist, list(range(1, n + 1))


@pytest.mark.parametrize("seed", range(4))
def test_asymmetric_costs_are_ordered_by_their_true_cost(seed: int) -> None:
    """Exact for few (Held-Karp takes any matrix); for many, local search never reports a tour
    costlier than its own construction, measured with the asymmetric costs themselves."""
    dist, visits = _area_like(7, seed)
    exact = order_stops(dist, 0, visits, len(dist) - 1)
    assert exact.exact and exact.length_m == pytest.approx(brute_force(dist, 0, visits, len(dist) - 1, {}))
    dist, visits = _area_like(30, seed)
    near = order_stops(dist, 0, visits, len(dist) - 1, perturbation_rounds=5)
    greedy = order_stops(dist, 0, visits, len(dist) - 1, method="distance")
    assert sorted(near.order) == visits
    assert near.length_m == pytest.approx(tour_length(dist, 0, near.order, len(dist) - 1))
    assert near.length_m <= greedy.length_m + 1e-6


def test_costs_symmetric_within_rounding_order_as_symmetric_ones() -> None:
    """Shortest-path rows solved from either end differ in the last bits: the same order."""
    rng = np.random.default_rng(5)
    pts = rng.uniform(0, 1000, (32, 2))
    dist = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
    noisy = dist * (1 + rng.uniform(-1e-13, 1e-13, dist.shape))
    visits = list(range(1, 31))
    assert order_stops(noisy, 0, visits, 31).order == order_stops(dist, 0, visits, 31).order
