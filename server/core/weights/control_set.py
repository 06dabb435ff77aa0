"""The weight table of one control set: regions, influence sets, eq. (5) (docs/ALGORITHM.md §2-§5).

Section and fix numbers refer to docs/ALGORITHM.md. [impl] choices where the paper is silent,
all deterministic:

* neighbours (§2.1): a vertex equally near several FPs counts for all of them
  (:func:`server.core.geodesic.region_adjacency`), so a tie on a mirror plane cannot make an FP
  a neighbour while its mirror image is not;
* search radius (§2.5): each FP's Dijkstra stops at an upper bound of its farthest neighbour
  (>= d_cap, the largest d the robust modes allow; times ``support_scale``); faithful mode,
  whose one-neighbour d = d_12 / cos is unbounded, doubles the radius while passing vertices
  touch its edge. One bounded search per FP, each to its own radius, was measured faster than
  batching sources under a shared limit (1.8 s vs 2.3-3.0 s for 60 FPs at 1M vertices).

Shapes: verts (V, 3) float64 mesh units; fps (K,) int64 vertex of each FP; control (S,) int64
positions in ``fps`` of the control set's FPs, ascending.
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from server.core.geodesic import EdgeGraph, distances_from, region_adjacency, voronoi
from server.core.weights.influence import graph_diameter_bound, influence_set, touches_frontier
from server.core.weights.params import Mode, ProgressFn, WeightParams
from server.core.weights.tables import WeightTable
from server.errors import WeightsError

Influence = tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]
"""(N,) int64 vertices, (N,) float64 raw weights W, (N,) float64 distances d_iP."""


def control_set_table(
    verts: NDArray[np.float64],
    graph: EdgeGraph,
    fps: NDArray[np.int64],
    control: NDArray[np.int64],
    params: WeightParams,
    timings: dict[str, float],
    progress: ProgressFn | None,
    support: NDArray[np.float64] | None = None,
) -> WeightTable:
    """One control set's table. ``support`` (S,) replaces eqs. (1)-(2) by a fixed isotropic
    d_i(P) per FP of the control set (the detail level of
    :func:`server.core.weights.two_scale.two_scale_table`). Adds its seconds to ``timings``."""
    n = verts.shape[0]
    src = fps[control]
    s_count = src.size
    t = time.perf_counter()
    neighbours, limit = neighbours_and_limits(graph, src)
    timings["regions"] = timings.get("regions", 0.0) + time.perf_counter() - t

    t = time.perf_counter()
    rows_v: list[NDArray[np.int64]] = []
    rows_k: list[NDArray[np.int64]] = []
    rows_w: list[NDArray[np.float64]] = []
    rows_d: list[NDArray[np.float64]] = []
    t_dij = 0.0
    for s in range(s_count):
        fixed = None if support is None else float(support[s])
        picked, seconds = _fp_influence(
            verts, graph, src, s, neighbours[s], float(limit[s]), params, fixed
        )
        t_dij += seconds
        if picked is not None:
            v, w, dp = picked
            rows_v.append(v)
            rows_k.append(np.full(v.size, control[s], dtype=np.int64))
            rows_w.append(w)
            rows_d.append(dp)
        if progress is not None:
            progress("weights", s + 1, s_count)
    timings["dijkstra"] = timings.get("dijkstra", 0.0) + t_dij
    timings["weights"] = timings.get("weights", 0.0) + time.perf_counter() - t - t_dij

    t = time.perf_counter()
    table = assemble_table(n, src, control, params, rows_v, rows_k, rows_w, rows_d)
    timings["assemble"] = timings.get("assemble", 0.0) + time.perf_counter() - t
    return table


def neighbours_and_limits(
    graph: EdgeGraph, src: NDArray[np.int64]
) -> tuple[list[list[int]], NDArray[np.float64]]:
    """§2.1 regions and neighbours of the sources ``src`` (S,): each one's neighbours (positions
    in ``src``) and (S,) float64 an upper bound of the surface distance to its farthest one."""
    s_count = src.size
    vor = voronoi(graph, src)
    pairs, bound = region_adjacency(graph, vor, s_count)
    neighbours: list[list[int]] = [[] for _ in range(s_count)]
    limit = np.zeros(s_count)
    for (i, j), b in zip(pairs.tolist(), bound.tolist(), strict=True):
        neighbours[i].append(j)
        neighbours[j].append(i)
        limit[i] = max(limit[i], b)
        limit[j] = max(limit[j], b)
    return neighbours, limit


def _fp_influence(
    verts: NDArray[np.float64],
    graph: EdgeGraph,
    src: NDArray[np.int64],
    s: int,
    neighbours: list[int],
    limit: float,
    params: WeightParams,
    support: float | None,
) -> tuple[Influence | None, float]:
    """FP ``s``'s influence set after a Dijkstra bounded by its ``limit`` (mesh units), widened
    as faithful mode needs; and the seconds spent in Dijkstra. ``support``: see
    :func:`server.core.weights.influence.influence_set`."""
    t1 = time.perf_counter()
    # Slight slack so a path of exactly `limit` (a neighbour FP) is not cut off.
    reach = limit * params.support_scale if support is None else support
    lim = reach * (1.0 + 1e-9)
    d_s = distances_from(graph, src[s : s + 1], lim)[0]
    t_dij = time.perf_counter() - t1
    # A fixed support needs no neighbours (and its search may stop short of them).
    nb = np.asarray(sorted(neighbours) if support is None else [], dtype=np.int64)
    d_nb = d_s[src[nb]] if nb.size else np.empty(0)
    if nb.size and not np.all(np.isfinite(d_nb)):  # cannot happen: limit >= bound
        raise WeightsError(f"internal: neighbour distance beyond the limit for FP #{s}")
    # Order neighbours by (d_ij, FP index): with the stable angle sort of the kernel, equal
    # angles go to the nearer neighbour, a rule that commutes with mirroring (the index alone
    # would not: mirror images swap index order).
    by_distance = np.lexsort((nb, d_nb))
    nb, d_nb = nb[by_distance], d_nb[by_distance]
    lim_s = lim
    while True:
        picked = influence_set(verts, graph, src, s, nb, d_s, d_nb, params, support)
        if picked is None or params.mode is not Mode.FAITHFUL or not np.isfinite(lim_s):
            break
        # Faithful 1-neighbour d = d12/cos is unbounded: widen until nothing passes at
        # the edge of the searched disc.
        if not touches_frontier(graph, picked[0], d_s):
            break
        lim_s = lim_s * 2.0 if lim_s * 2.0 < graph_diameter_bound(graph) else np.inf
        t1 = time.perf_counter()
        d_s = distances_from(graph, src[s : s + 1], lim_s)[0]
        t_dij += time.perf_counter() - t1
    return picked, t_dij


def assemble_table(
    n: int,
    src: NDArray[np.int64],
    control: NDArray[np.int64],
    params: WeightParams,
    rows_v: list[NDArray[np.int64]],
    rows_k: list[NDArray[np.int64]],
    rows_w: list[NDArray[np.float64]],
    rows_d: list[NDArray[np.float64]],
) -> WeightTable:
    """Eq. (5) normalisation, fixes 1/2/3/8, and the CSR layout."""
    if rows_v:
        v = np.concatenate(rows_v)
        k = np.concatenate(rows_k)
        w = np.concatenate(rows_w)
        dp = np.concatenate(rows_d)
    else:
        v = np.empty(0, np.int64)
        k = np.empty(0, np.int64)
        w = np.empty(0)
        dp = np.empty(0)
    # Fix 1: an FP's vertex moves exactly with it; whatever else reached it is dropped.
    is_fp = np.zeros(n, dtype=np.bool_)
    is_fp[src] = True
    keep = ~is_fp[v]
    v, k, w, dp = v[keep], k[keep], w[keep], dp[keep]

    wd = w / dp
    denom = np.bincount(v, wd, minlength=n)
    coef = wd / denom[v]
    if params.mode is not Mode.FAITHFUL:
        coverage = np.bincount(v, w, minlength=n)
        coef *= np.minimum(1.0, coverage)[v]  # fix 2: fade where coverage < 1

    v = np.concatenate([v, src])
    k = np.concatenate([k, control])
    w = np.concatenate([w, np.ones(src.size)])
    dp = np.concatenate([dp, np.zeros(src.size)])
    coef = np.concatenate([coef, np.ones(src.size)])

    order = np.argsort(v * (int(k.max(initial=0)) + 1) + k, kind="stable")  # by (vertex, FP)
    v, k, w, dp, coef = v[order], k[order], w[order], dp[order], coef[order]
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(v, minlength=n), out=indptr[1:])
    return WeightTable(control.copy(), indptr, k, coef, w, dp)
