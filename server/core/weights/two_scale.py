"""Two-scale interpolation of one control set (docs/ALGORITHM.md §9.3; [impl], not the paper).

Isolated *coarse* FPs carry the broad skin field with the mode's own weights; clustered *detail*
FPs (lip contours, eyelids, nostrils) spread their residual motion over a short support set by
their own spacing. Chosen by ``WeightParams.two_scale`` (robust and continuous only).
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from server.core.geodesic import EdgeGraph, distances_from, region_adjacency, voronoi
from server.core.weights.control_set import control_set_table
from server.core.weights.params import ProgressFn, WeightParams
from server.core.weights.tables import WeightTable

COARSE_SPACING_RATIO = 1.5
"""two-scale: an FP is coarse when its nearest neighbour FP is at least this many times the
median nearest-neighbour distance of the control set (surface distances; scale-free)."""

DETAIL_SUPPORT_RATIO = 2.0
"""two-scale: a detail FP's residual support radius, in units of the distance to its second
nearest neighbour FP (the second, because FPs often come in close pairs: inner/outer lip
corners, eyelid pairs; the nearest one would say nothing about the local spacing)."""


def neighbour_spacing(
    graph: EdgeGraph, src: NDArray[np.int64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(S,) surface distances from each source to its nearest, second-nearest (the nearest
    again when it has one) and farthest §2.1 neighbour (d_cap of fix 4); ``inf`` for none."""
    s_count = src.size
    vor = voronoi(graph, src)
    pairs, bound = region_adjacency(graph, vor, s_count)
    bounds: list[list[float]] = [[] for _ in range(s_count)]
    partners: list[list[int]] = [[] for _ in range(s_count)]
    for (i, j), b in zip(pairs.tolist(), bound.tolist(), strict=True):
        bounds[i].append(b)
        bounds[j].append(b)
        partners[i].append(j)
        partners[j].append(i)
    nn1 = np.full(s_count, np.inf)
    nn2 = np.full(s_count, np.inf)
    far = np.full(s_count, np.inf)
    for s in range(s_count):
        if not partners[s]:
            continue
        # Every neighbour is within its pair's upper bound.
        d_s = distances_from(graph, src[s : s + 1], max(bounds[s]) * (1.0 + 1e-9))[0]
        d_nb = np.sort(d_s[src[np.asarray(partners[s])]])
        nn1[s], nn2[s], far[s] = d_nb[0], d_nb[min(1, d_nb.size - 1)], d_nb[-1]
    return nn1, nn2, far


def two_scale_table(
    verts: NDArray[np.float64],
    graph: EdgeGraph,
    fps: NDArray[np.int64],
    control: NDArray[np.int64],
    params: WeightParams,
    timings: dict[str, float],
    progress: ProgressFn | None,
) -> WeightTable:
    """Two-level interpolation of one control set ([impl], not in the paper).

    Why: eq. (2) sizes an FP's support by the distance to the next FP in P's direction. At the
    edge of a dense cluster (the lip corners, with no FP in the skin ring around the mouth)
    that is the far cheek or chin FP, 4-7 cm away, and normalised eq. (5) then gives the ring
    75-98 % of the corner's motion; the tracked face moves it ~60 %. Classical multilevel
    scattered-data interpolation sizes each level's support by that level's own spacing:

    1. coarse FPs: nearest neighbour >= ``COARSE_SPACING_RATIO`` x the median nearest-neighbour
       distance. Their table C is the mode's own (eqs. 1-5 and fixes) over the coarse FPs only:
       the broad field, C x D.
    2. every FP's residual r_k = D_k - (C x D)(FP_k) (zero at the coarse FPs) is spread with a
       table F of the mode's kernel and coverage fade but a fixed support of
       ``DETAIL_SUPPORT_RATIO`` x the FP's second-nearest neighbour distance, capped at its
       farthest neighbour (fix 4's d_cap).

    delta = C D + F (D - C[fp rows] D): one linear map, interpolating at every FP (row k of
    C + F (I - C[fp rows]) is e_k), rows summing to 1 where the coarse coverage is >= 1.
    Falls back to the plain table when fewer than 2 FPs are coarse or none is detail.
    """
    t = time.perf_counter()
    src = fps[control]
    nn1, nn2, far = neighbour_spacing(graph, src)
    finite = nn1[np.isfinite(nn1)]
    coarse = np.zeros(src.size, dtype=np.bool_)
    if finite.size:
        coarse = nn1 >= COARSE_SPACING_RATIO * float(np.median(finite))
    timings["spacing"] = timings.get("spacing", 0.0) + time.perf_counter() - t
    if coarse.sum() < 2 or coarse.all():
        return control_set_table(verts, graph, fps, control, params, timings, progress)
    coarse_tab = control_set_table(verts, graph, fps, control[coarse], params, timings, progress)
    # Never beyond the farthest neighbour (robust's cap, fix 4): a bump, not a new reach.
    support = np.minimum(DETAIL_SUPPORT_RATIO * nn2, far)
    support = np.where(np.isfinite(support), support, 0.0)
    detail_tab = control_set_table(verts, graph, fps, control, params, timings, progress, support)
    t = time.perf_counter()
    table = combine_levels(src, control, int(fps.size), coarse_tab, detail_tab)
    timings["assemble"] = timings.get("assemble", 0.0) + time.perf_counter() - t
    return table


def combine_levels(
    src: NDArray[np.int64],
    control: NDArray[np.int64],
    k: int,
    coarse: WeightTable,
    detail: WeightTable,
) -> WeightTable:
    """The table of C + F (I - C[fp rows]) (see :func:`two_scale_table`)."""
    from scipy.sparse import csr_matrix

    n = coarse.vertex_count

    def mat(t: WeightTable, values: NDArray[np.float64]) -> csr_matrix:
        return csr_matrix((values, t.columns, t.indptr), shape=(n, k))

    c = mat(coarse, coarse.coef)
    f = mat(detail, detail.coef)
    # Column j of F belongs to FP position j, whose residual is D_j - row src[j] of C D.
    lift = csr_matrix((np.ones(src.size), (control, src)), shape=(k, n))
    total = (c + f - f @ (lift @ c)).tocsr()
    # Fix 1 exactly, whatever the float noise of the product.
    is_fp = np.zeros(n, dtype=np.bool_)
    is_fp[src] = True
    coo = total.tocoo()
    keep = ~is_fp[coo.row] & (np.abs(coo.data) > 1e-12)
    rows = np.concatenate([coo.row[keep], src]).astype(np.int64)
    cols = np.concatenate([coo.col[keep], control]).astype(np.int64)
    coef = np.concatenate([coo.data[keep], np.ones(src.size)])
    order = np.lexsort((cols, rows))
    rows, cols, coef = rows[order], cols[order], coef[order]
    # Raw weights and distances of whichever level holds the entry (both levels measure the
    # same surface distance, so they agree where both do).
    key = rows * k + cols
    weight = np.zeros(rows.size)
    distance = np.full(rows.size, np.inf)
    for t in (coarse, detail):
        query = np.repeat(np.arange(n), t.row_lengths()) * k + t.columns
        pos = np.minimum(np.searchsorted(key, query), key.size - 1)
        hit = key[pos] == query  # entries that cancelled out of the sum are gone
        np.maximum.at(weight, pos[hit], t.weight[hit])
        np.minimum.at(distance, pos[hit], t.distance[hit])
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=n), out=indptr[1:])
    return WeightTable(control.copy(), indptr, cols, coef, weight, distance)
