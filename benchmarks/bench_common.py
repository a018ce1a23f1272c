"""Reference orderings shared by the benchmark and the peer pipeline (pure Python + OR-Tools).

Kept free of the project's modules and of numpy-version specifics, so that the peer interpreter
(its own venv, numpy<2) and the main one run the very same code.

- :func:`exact_order`: brute force over all visiting orders that respect the precedence
  constraints (depth-first over the permutations, pruned by branch and bound). Exact.
- :func:`nearest_neighbour_order`: the paper's phase 1, "sort task locations by distance":
  always fly to the nearest stop whose predecessors are done.
- :func:`ortools_order`: OR-Tools routing (one vehicle, fixed start and end nodes).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

INF = float("inf")


def _as_lists(dist) -> list[list[float]]:
    return [[float(x) for x in row] for row in dist]


def tour_length(dist, start: int, order: Sequence[int], end: int | None) -> float:
    nodes = [start, *order] + ([end] if end is not None else [])
    return float(sum(dist[a][b] for a, b in itertools.pairwise(nodes)))


def nearest_neighbour_order(dist, start: int, visits: Sequence[int], end: int | None,
                            before: dict[int, set[int]]) -> tuple[list[int], float]:
    d = _as_lists(dist)
    done: set[int] = set()
    order: list[int] = []
    current = start
    remaining = list(visits)
    while remaining:
        ready = [v for v in remaining if before.get(v, set()) <= done]
        if not ready:
            raise ValueError("precedence constraints admit no order")
        nxt = min(ready, key=lambda v: (d[current][v], v))
        order.append(nxt)
        done.add(nxt)
        remaining.remove(nxt)
        current = nxt
    return order, tour_length(d, start, order, end)


def exact_order(dist, start: int, visits: Sequence[int], end: int | None, before: dict[int, set[int]],
                node_budget: int = 20_000_000) -> tuple[list[int], float, int] | None:
    """The optimal order by exhaustive search over precedence-respecting permutations.

    Branch and bound: a partial order is abandoned once its length plus, for every stop still
    to visit (and the end), the shortest edge into it, cannot beat the best complete order found.
    Returns (order, length, nodes explored), or None when ``node_budget`` is exhausted.
    """
    d = _as_lists(dist)
    visits = list(visits)
    n = len(visits)
    idx = {v: k for k, v in enumerate(visits)}
    pred_mask = [0] * n
    for v, ps in before.items():
        if v in idx:
            for p in ps:
                if p in idx:
                    pred_mask[idx[v]] |= 1 << idx[p]
    # cheapest way into each visit (from start or another visit) and into the end
    min_in = [min(d[u][v] for u in [start, *visits] if u != v) for v in visits]
    end_in = min(d[u][end] for u in visits) if (end is not None and visits) else 0.0
    seed_order, best = nearest_neighbour_order(d, start, visits, end, before)
    best_order = [idx[v] for v in seed_order]
    full = (1 << n) - 1
    explored = 0
    path: list[int] = []
    row_start = d[start]
    rows = [d[v] for v in visits]
    to_end = [d[v][end] if end is not None else 0.0 for v in visits]

    def dfs(cur_row: list[float], mask: int, length: float, rest_lb: float) -> None:
        nonlocal best, best_order, explored
        explored += 1
        if explored > node_budget:
            raise TimeoutError
        if mask == full:
            total = length + (to_end[path[-1]] if path else 0.0)
            if total < best - 1e-9:
                best, best_order = total, list(path)
            return
        for k in range(n):
            bit = 1 << k
            if mask & bit or (pred_mask[k] & mask) != pred_mask[k]:
                continue
            step = length + cur_row[visits[k]]
            lb = rest_lb - min_in[k]
            if step + lb >= best - 1e-9:
                continue
            path.append(k)
            dfs(rows[k], mask | bit, step, lb)
            path.pop()

    try:
        dfs(row_start, 0, 0.0, sum(min_in) + end_in)
    except TimeoutError:
        return None
    order = [visits[k] for k in best_order]
    return order, tour_length(d, start, order, end), explored


def ortools_order(dist, start: int, visits: Sequence[int], end: int, *, time_limit_s: float = 3.0,
                  guided: bool = True, scale: float = 1000.0) -> tuple[list[int], float]:
    """OR-Tools routing over ``visits`` from ``start`` to ``end`` (no precedence constraints).

    Costs are the distances in millimetres, rounded to integers (OR-Tools needs integers).
    ``guided``: guided local search until ``time_limit_s``; otherwise the default local search,
    which stops at its first local optimum.
    """
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    d = _as_lists(dist)
    nodes = [start, *visits, end]
    m = len(nodes)
    cost = [[0 if i == j else round(d[nodes[i]][nodes[j]] * scale) if math.isfinite(d[nodes[i]][nodes[j]])
             else 10**12 for j in range(m)] for i in range(m)]
    manager = pywrapcp.RoutingIndexManager(m, 1, [0], [m - 1])
    routing = pywrapcp.RoutingModel(manager)

    def cb(i: int, j: int) -> int:
        return cost[manager.IndexToNode(i)][manager.IndexToNode(j)]

    transit = routing.RegisterTransitCallback(cb)
    routing.SetArcCostEvaluatorOfAllVehicles(transit)
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    if guided:
        params.local_search_metaheuristic = routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
        params.time_limit.FromMilliseconds(int(time_limit_s * 1000))
    solution = routing.SolveWithParameters(params)
    if solution is None:
        raise RuntimeError("OR-Tools found no solution")
    order: list[int] = []
    index = routing.Start(0)
    while not routing.IsEnd(index):
        node = manager.IndexToNode(index)
        if 0 < node < m - 1:
            order.append(nodes[node])
        index = solution.Value(routing.NextVar(index))
    return order, tour_length(d, start, order, end)
