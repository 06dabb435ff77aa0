"""One FP's influence set (docs/ALGORITHM.md §2.2-§2.5): the vertices it moves, W and d_iP.

Section and fix numbers refer to docs/ALGORITHM.md. For every vertex P reached from an FP, the
reach d_i(P) comes from the angle criterion (§2.2, eq. 1) and the weighted distance (§2.3,
eq. 2): the two smallest angles' weighted mean of the neighbours' d_ij, ``d_12 / cos`` for one
neighbour, and in the robust modes the cap d_cap = max_j d_ij (fix 4) and d = d_cap when no
neighbour passes (fix 5); ``continuous`` averages over every passing neighbour (fix 6). P is in
the set when d_iP < d_i(P), strictly (fix 8), with W = sin(pi/2 (1 - d_iP / d_i(P))) (§2.4).

[impl] choices, all deterministic:

* angles are between 3-D vectors; equal angles go to the nearer neighbour (d_ij), then the lower
  FP index (fix 10), a rule that commutes with mirroring;
* d_iP is the surface distance of the chosen metric, and the set is the connected piece,
  through passing vertices, of the passing vertices around FP_i (§2.5): an influence region
  grows only through vertices that pass;
* the search radius of each FP's Dijkstra is chosen by
  :mod:`server.core.weights.control_set`; in ``faithful`` mode, whose one-neighbour
  d = d_12 / cos is unbounded, :func:`touches_frontier` tells it to widen the search.

:data:`limit_distance_kernel` is the compiled eq. (1)-(2) kernel; :func:`limit_distance_reference`
is its NumPy statement, for checking it.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from server.core.geodesic import EdgeGraph
from server.core.weights.params import Mode, WeightParams

MODE_CODE = {Mode.FAITHFUL: 0, Mode.ROBUST: 1, Mode.CONTINUOUS: 2}
"""The kernel's integer for each mode (numba takes no enums)."""


def _limit_distance_py(
    verts: NDArray[np.float64],
    reached: NDArray[np.int64],
    origin: int,
    nb_pos: NDArray[np.float64],
    d_nb: NDArray[np.float64],
    mode: int,
    cos_limit: float,
    d_cap: float,
    out: NDArray[np.float64],
) -> None:
    """out[i] = d_origin(P) of eqs. (1)-(2) with the mode's fixes, P = reached[i]; 0 = none.

    ``verts`` (V, 3) float64 mesh units; ``reached`` (R,) vertices; ``nb_pos`` (M, 3) and
    ``d_nb`` (M,) the origin FP's neighbours' positions and surface distances d_ij; ``mode`` a
    :data:`MODE_CODE`; ``cos_limit`` the cosine of the eq. (1) limit; ``d_cap`` max d_ij;
    ``out`` (R,) float64, written.

    Neighbours arrive sorted by (d_ij, FP index), and a later neighbour displaces an earlier
    one only with a strictly smaller angle: ties go to the nearer one (fix 10).
    Compiled by numba; :func:`limit_distance_reference` is the NumPy statement of the same.
    """
    m = nb_pos.shape[0]
    ox, oy, oz = verts[origin, 0], verts[origin, 1], verts[origin, 2]
    nbx = np.empty(m)
    nby = np.empty(m)
    nbz = np.empty(m)
    nbn = np.empty(m)
    for j in range(m):
        nbx[j] = nb_pos[j, 0] - ox
        nby[j] = nb_pos[j, 1] - oy
        nbz[j] = nb_pos[j, 2] - oz
        nbn[j] = np.sqrt(nbx[j] ** 2 + nby[j] ** 2 + nbz[j] ** 2)
    for i in range(reached.shape[0]):
        p = reached[i]
        vx, vy, vz = verts[p, 0] - ox, verts[p, 1] - oy, verts[p, 2] - oz
        vn = np.sqrt(vx * vx + vy * vy + vz * vz)
        best1, best2 = -1, -1
        c1, c2 = -2.0, -2.0
        num, den = 0.0, 0.0
        for j in range(m):
            denom = vn * nbn[j]
            # Coincident positions have no direction: treat them as straight ahead.
            c = 1.0 if denom == 0.0 else (vx * nbx[j] + vy * nby[j] + vz * nbz[j]) / denom
            c = min(1.0, max(-1.0, c))
            if not c > cos_limit:
                continue
            if mode == 2:
                num += min(d_nb[j], d_cap * c)  # cos x min(d_ij / cos, d_cap)
                den += c
            elif c > c1:
                best2, c2 = best1, c1
                best1, c1 = j, c
            elif c > c2:
                best2, c2 = j, c
        if mode == 2:
            out[i] = num / den if den > 0.0 else d_cap
        elif best2 >= 0:
            out[i] = (d_nb[best1] * c1 + d_nb[best2] * c2) / (c1 + c2)
        elif best1 >= 0:
            one = d_nb[best1] / c1
            out[i] = one if mode == 0 else min(one, d_cap)  # fix 4
        else:
            out[i] = 0.0 if mode == 0 else d_cap  # faithful: no influence; fix 5


limit_distance_kernel = numba.njit(cache=True, nogil=True)(_limit_distance_py)
"""The compiled :func:`_limit_distance_py`."""


def limit_distance_reference(
    verts: NDArray[np.float64],
    reached: NDArray[np.int64],
    origin: int,
    nb_pos: NDArray[np.float64],
    d_nb: NDArray[np.float64],
    mode: Mode,
    angle_limit: float,
) -> NDArray[np.float64]:
    """The NumPy statement of eqs. (1)-(2) and fixes 4-6, for checking the compiled kernel."""
    d_cap = float(d_nb.max())
    vec = verts[reached] - verts[origin]
    nbv = nb_pos - verts[origin]
    norm = np.linalg.norm(vec, axis=1)
    nb_norm = np.linalg.norm(nbv, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = (vec @ nbv.T) / (norm[:, None] * nb_norm[None, :])
    cos = np.where(np.isfinite(cos), np.clip(cos, -1.0, 1.0), 1.0)
    passes = cos > math.cos(angle_limit)
    n_pass = passes.sum(axis=1)
    if mode is Mode.CONTINUOUS:
        c = np.where(passes, cos, 0.0)
        e = np.minimum(d_nb[None, :] / np.where(passes, cos, 1.0), d_cap)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.asarray(np.where(n_pass > 0, (c * e).sum(1) / c.sum(1), d_cap))
    order = np.argsort(-np.where(passes, cos, -np.inf), axis=1, kind="stable")
    first = order[:, 0]
    second = order[:, 1] if d_nb.size > 1 else first
    rows = np.arange(reached.size)
    c2, c3 = cos[rows, first], cos[rows, second]
    with np.errstate(invalid="ignore", divide="ignore"):
        two = (d_nb[first] * c2 + d_nb[second] * c3) / (c2 + c3)
        one = d_nb[first] / c2
    if mode is Mode.FAITHFUL:
        none = 0.0
    else:
        one, none = np.minimum(one, d_cap), d_cap
    return np.asarray(np.where(n_pass >= 2, two, np.where(n_pass == 1, one, none)))


def graph_diameter_bound(graph: EdgeGraph) -> float:
    """An upper bound of any shortest path on ``graph``: the sum of its edge lengths."""
    return float(graph.lengths.sum())


def touches_frontier(graph: EdgeGraph, picked: NDArray[np.int64], d_s: NDArray[np.float64]) -> bool:
    """True if a picked vertex has a mesh neighbour the bounded search did not reach."""
    ptr, idx = graph.indptr, graph.indices
    starts, ends = ptr[picked], ptr[picked + 1]
    lens = ends - starts
    if lens.sum() == 0:
        return False
    flat = np.repeat(starts - np.cumsum(lens) + lens, lens) + np.arange(lens.sum())
    return bool(np.any(~np.isfinite(d_s[idx[flat]])))


def influence_set(
    verts: NDArray[np.float64],
    graph: EdgeGraph,
    src: NDArray[np.int64],
    s: int,
    nb: NDArray[np.int64],
    d_s: NDArray[np.float64],
    d_nb: NDArray[np.float64],
    params: WeightParams,
    support: float | None = None,
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]] | None:
    """FP ``s``'s influence set (§2.2-2.5): vertices, raw weights W and distances d_iP.

    ``verts`` (V, 3) float64 mesh units; ``src`` (S,) the vertex of each FP of the control set,
    ``s`` a position in it; ``nb`` (M,) its neighbours' positions in ``src``, sorted by
    (d_ij, FP index), and ``d_nb`` (M,) their surface distances; ``d_s`` (V,) float64 surface
    distances from the FP (``inf`` beyond the search). Returns (N,) int64 vertices, (N,) float64
    W in (0, 1] and (N,) float64 d_iP, or None when the FP influences nothing.

    ``support``: a fixed d_i(P) for every P instead of eqs. (1)-(2) (two-scale detail level).
    The FP's own vertex is not included (fix 1 sets its row separately).
    """
    origin = src[s]
    reached = np.flatnonzero(np.isfinite(d_s))
    reached = reached[reached != origin]
    if support is not None:
        reached = reached[d_s[reached] < support]
        if reached.size == 0:
            return None
        # Connected already: a shortest path's prefix is shorter than the path.
        d_p = d_s[reached]
        return reached, np.sin(0.5 * math.pi * (1.0 - d_p / support)), d_p
    if reached.size == 0 or nb.size == 0:
        return None
    d_cap = float(d_nb.max())
    if params.mode is not Mode.FAITHFUL:
        # d <= d_cap there, so nothing farther can pass.
        reached = reached[d_s[reached] < d_cap * params.support_scale]
    d_p = d_s[reached]
    d = np.empty(reached.size)
    limit_distance_kernel(
        verts,
        reached,
        int(origin),
        np.ascontiguousarray(verts[src[nb]]),
        d_nb,
        MODE_CODE[params.mode],
        math.cos(params.angle_limit),
        d_cap,
        d,
    )
    if params.support_scale != 1.0:
        d *= params.support_scale
    inside = d_p < d  # strict (fix 8)
    if not np.any(inside):
        return None
    cand = reached[inside]
    # §2.5 [impl]: the influence region grows only through passing vertices, so keep the
    # connected piece of the passing set that contains the FP.
    keep = component_with(graph, origin, cand)
    sel = np.flatnonzero(inside)[keep]
    v = reached[sel]
    w = np.sin(0.5 * math.pi * (1.0 - d_p[sel] / d[sel]))
    return v, w, d_p[sel]


def component_with(graph: EdgeGraph, origin: int, cand: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Mask over ``cand``: vertices connected to ``origin`` through ``cand`` vertices only."""
    mark = np.zeros(graph.matrix.shape[0], dtype=np.int8)  # type: ignore[attr-defined]
    keep = np.empty(cand.size, dtype=np.bool_)
    _grow_jit(graph.indptr, graph.indices, int(origin), cand, mark, keep)
    return keep


def _grow_py(
    indptr: NDArray[np.int32],
    indices: NDArray[np.int32],
    origin: int,
    cand: NDArray[np.int64],
    mark: NDArray[np.int8],
    keep: NDArray[np.bool_],
) -> None:
    """Breadth-first search from ``origin`` through vertices in ``cand`` (compiled by numba).

    ``mark`` is V zeros of scratch: 1 = candidate, 2 = reached.
    """
    for v in cand:
        mark[v] = 1
    queue = np.empty(cand.size + 1, dtype=np.int64)
    queue[0] = origin
    mark[origin] = 2
    head, tail = 0, 1
    while head < tail:
        u = queue[head]
        head += 1
        for k in range(indptr[u], indptr[u + 1]):
            w = indices[k]
            if mark[w] == 1:
                mark[w] = 2
                queue[tail] = w
                tail += 1
    for i in range(cand.size):
        keep[i] = mark[cand[i]] == 2


_grow_jit = numba.njit(cache=True, nogil=True)(_grow_py)
