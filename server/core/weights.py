"""Feature-point deformation weights: the initialisation step of deformation.md §2-§5.

Given a mesh and its feature points (FPs), compute for every vertex P and every FP_i that
influences it the weight W_iP (eq. 3/4) and the normalised linear coefficient of eq. (5):

    c_iP = (W_iP / d_iP) / sum_k (W_kP / d_kP)     [x min(1, sum_k W_kP) in robust modes, fix 2]

so that a frame is ``delta_P = sum_i c_iP D_i``. One table per distinct per-axis control set (§4).

Modes (§5): ``faithful`` = fixes 1, 3, 8, 9, 10; ``robust`` (default) = + 2, 4, 5;
``continuous`` = robust + 6. All arithmetic is float64.

Surface distance (§1): ``faithful`` uses shortest edge paths, the spec's reading; ``robust``
and ``continuous`` default to the finer *unfolded* metric (edge paths plus the straight path
across each pair of adjacent triangles, :func:`server.core.geodesic.unfolded_shortcuts`), which
removes most of the edge-path zigzag without ever crossing a hole. ``WeightParams.metric``
chooses either for any mode; ``WeightParams.support_scale`` (robust/continuous, default 1)
widens every support. Both were measured on a tracked real face (``facecast bench fidelity
--variants``): unfolded -2 % mean / -10 % p95 error for robust; support x1.15 a further -2 %.

``WeightParams.two_scale`` (robust/continuous, off by default) splits the FPs into isolated
*coarse* FPs, which carry the broad skin field with the mode's own weights, and clustered
*detail* FPs (lip contours, eyelids, nostrils), whose residual motion is spread over a short
support set by their own spacing: see :func:`_two_scale_table`.

Choices where the paper is silent ([impl] in deformation.md), all deterministic:

* neighbours (§2.1): a vertex equally near several FPs counts for all of them, so a tie on a
  mirror plane cannot make an FP a neighbour while its mirror image is not;
* angles (eq. 1) are between 3-D vectors; equal angles go to the nearer neighbour (d_ij),
  then the lower FP index (fix 10) — a rule that commutes with mirroring;
* influence sets (§2.5): d_iP is the surface distance of the chosen metric; the set is the
  connected piece, through passing vertices, of the passing vertices around FP_i;
* search radius: each FP's Dijkstra stops at an upper bound of its farthest neighbour
  (>= d_cap, the largest d the robust modes allow; times ``support_scale``); faithful mode,
  whose one-neighbour d = d_12 / cos is unbounded, doubles the radius while passing vertices
  touch its edge.

Shapes: vertices (V, 3) float64 mesh units; triangles (F, 3) int; fp_vertices (K,) int64;
masks (K, 3) bool (True = the FP is a control point along that axis).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum

import numba
import numpy as np
from numpy.typing import NDArray

from server.core.geodesic import EdgeGraph, distances_from, edge_graph, region_adjacency, voronoi
from server.errors import WeightsError

ALGORITHM_VERSION = 3
"""Bumped whenever the weights a given input produces change (invalidates caches)."""

ProgressFn = Callable[[str, int, int], None]
"""progress(stage, done, total): called during long computations."""

COARSE_SPACING_RATIO = 1.5
"""two-scale: an FP is coarse when its nearest neighbour FP is at least this many times the
median nearest-neighbour distance of the control set (surface distances; scale-free)."""

DETAIL_SUPPORT_RATIO = 2.0
"""two-scale: a detail FP's residual support radius, in units of the distance to its second
nearest neighbour FP (the second, because FPs often come in close pairs: inner/outer lip
corners, eyelid pairs; the nearest one would say nothing about the local spacing)."""


class Mode(StrEnum):
    """Which of the §5 fixes apply."""

    FAITHFUL = "faithful"
    ROBUST = "robust"
    CONTINUOUS = "continuous"

    @classmethod
    def parse(cls, value: str | Mode) -> Mode:
        try:
            return cls(value)
        except ValueError:
            names = ", ".join(m.value for m in cls)
            raise WeightsError(f"unknown weights mode {value!r}: use one of {names}") from None


class Metric(StrEnum):
    """How surface distance is measured (deformation.md §1)."""

    EDGES = "edges"
    """Shortest path along mesh edges: the spec's [impl] reading of the paper (faithful)."""
    UNFOLDED = "unfolded"
    """Edges plus straight paths across each pair of adjacent triangles
    (:func:`server.core.geodesic.unfolded_shortcuts`): still the length of a real surface path,
    but without most of the edge-path zigzag (measured on the tracked real face: robust mean
    error -2 %, p95 -10 %, ``facecast bench fidelity --variants``)."""


@dataclass(frozen=True, slots=True)
class WeightParams:
    """Tunable parameters of the initialisation.

    ``angle_limit``: the eq. (1) limit in radians, in (0, pi/2]: a neighbour FP_j counts for the
    distance d of FP_i at P only if the angle (P - FP_i, FP_j - FP_i) is strictly below it.

    ``metric``: surface distance; ``None`` picks the mode's default: edge paths for
    ``faithful`` (the reference of §5), unfolded paths for ``robust`` and ``continuous``.

    ``support_scale``: robust/continuous only: multiplies every FP's d_i(P) (and its cap), so
    that neighbouring supports overlap instead of ending exactly at the neighbour FP. 1 is the
    paper; > 1 softens the flat plateau of eq. (5) around each FP (measured on the tracked
    face: 1.15 lowers the robust mean error a further ~2 %, p95 ~10 %; not the default, one
    take is too little evidence to tune on). Interpolation at the FPs is kept by fix 1.

    ``two_scale``: robust/continuous only: two-level interpolation (:func:`_two_scale_table`).
    Isolated FPs interpolate the broad motion with the mode's weights; every other FP adds its
    residual with a short isotropic support (``DETAIL_SUPPORT_RATIO`` x its second-nearest
    neighbour distance), so a dense cluster's motion (the lip corners) no longer reaches across
    an FP-free ring of skin at full strength. Still linear, interpolating, and a partition of
    unity where the coarse coverage is >= 1, but coefficients may be negative or above 1 (the
    residual correction). Measured on the tracked face: mean -8 %, p95 -32 %; not the default
    (eyes and cheeks slightly worse, one take). Weights caches must key on it.
    """

    mode: Mode = Mode.ROBUST
    angle_limit: float = math.pi / 2
    metric: Metric | None = None
    support_scale: float = 1.0
    two_scale: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "mode", Mode.parse(self.mode))
        if not (0.0 < self.angle_limit <= math.pi / 2 + 1e-12):
            raise WeightsError(
                f"angle_limit = {self.angle_limit!r} rad: must be in (0, pi/2] "
                "(eq. 2 needs positive cosines)"
            )
        if self.metric is None:
            default = Metric.EDGES if self.mode is Mode.FAITHFUL else Metric.UNFOLDED
            object.__setattr__(self, "metric", default)
        else:
            try:
                object.__setattr__(self, "metric", Metric(self.metric))
            except ValueError:
                names = ", ".join(m.value for m in Metric)
                raise WeightsError(f"unknown metric {self.metric!r}: use one of {names}") from None
        if not (math.isfinite(self.support_scale) and 1.0 <= self.support_scale <= 4.0):
            raise WeightsError(
                f"support_scale = {self.support_scale!r}: must be in [1, 4] (1 = the paper)"
            )
        if self.mode is Mode.FAITHFUL and self.support_scale != 1.0:
            raise WeightsError("support_scale != 1 is not the paper: use robust or continuous")
        object.__setattr__(self, "two_scale", bool(self.two_scale))
        if self.mode is Mode.FAITHFUL and self.two_scale:
            raise WeightsError(
                "two_scale needs the coverage fade (fix 2): use robust or continuous"
            )


@dataclass(slots=True)
class WeightTable:
    """Weights for one control set (the FPs constrained on one or more axes).

    Rows are vertices, columns are FP positions 0..K-1 in the face's FP order (only columns in
    ``control`` occur). CSR layout, rows sorted by column.

    Attributes:
        control: (S,) int64 FP positions in this control set, ascending.
        indptr: (V + 1,) int64.
        columns: (nnz,) int64 FP positions.
        coef: (nnz,) float64 normalised eq. (5) coefficients, in [0, 1] (two-scale: may be
            negative or above 1; see :class:`WeightParams`).
        weight: (nnz,) float64 raw W_iP (eq. 3), in (0, 1]; 1 at the FP itself (two-scale:
            the larger of the two levels' W; 0 where only the residual correction reaches).
        distance: (nnz,) float64 d_iP, surface distance from the FP (0 at the FP; two-scale:
            ``inf`` where only the residual correction reaches).
    """

    control: NDArray[np.int64]
    indptr: NDArray[np.int64]
    columns: NDArray[np.int64]
    coef: NDArray[np.float64]
    weight: NDArray[np.float64]
    distance: NDArray[np.float64]

    @property
    def vertex_count(self) -> int:
        return int(self.indptr.shape[0] - 1)

    def coef_matrix(self, k: int) -> object:
        """scipy ``csr_matrix`` (V, k) of the eq. (5) coefficients."""
        from scipy.sparse import csr_matrix

        return csr_matrix(
            (self.coef, self.columns, self.indptr), shape=(self.vertex_count, k), copy=False
        )

    def row_lengths(self) -> NDArray[np.int64]:
        return np.diff(self.indptr)

    def coverage(self) -> NDArray[np.float64]:
        """(V,) float64 sum of raw weights per vertex (fix 2 fades by min(1, coverage))."""
        rows = np.repeat(np.arange(self.vertex_count), self.row_lengths())
        return np.bincount(rows, self.weight, minlength=self.vertex_count).astype(np.float64)


@dataclass(slots=True)
class Weights:
    """All weights of one face: one :class:`WeightTable` per distinct control set.

    Attributes:
        vertex_count: V.
        fp_vertices: (K,) int64 vertex of each FP, in the face's FP order.
        masks: (K, 3) bool per-axis constraints.
        params: the parameters used.
        tables: the distinct tables.
        axis_table: (3,) int64: table index used for axis x, y, z (-1: no FP constrained there).
        timings: seconds per stage of the computation (not persisted).
    """

    vertex_count: int
    fp_vertices: NDArray[np.int64]
    masks: NDArray[np.bool_]
    params: WeightParams
    tables: list[WeightTable]
    axis_table: NDArray[np.int64]
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def fp_count(self) -> int:
        return int(self.fp_vertices.shape[0])

    @property
    def shared(self) -> bool:
        """True when all three axes use one table (the usual all-constrained FDP)."""
        return bool(np.all(self.axis_table == self.axis_table[0]) and self.axis_table[0] >= 0)

    def fp_weight(self, k: int) -> NDArray[np.float64]:
        """(V,) float64 raw weight of FP position ``k`` at each vertex, max over axes."""
        out = np.zeros(self.vertex_count)
        for table in self.tables:
            hit = table.columns == k
            if np.any(hit):
                rows = np.repeat(np.arange(self.vertex_count), table.row_lengths())[hit]
                np.maximum.at(out, rows, table.weight[hit])
        return out

    def with_rows(
        self,
        cleared: NDArray[np.int64],
        follow: NDArray[np.int64],
        follow_fp: int | None,
    ) -> Weights:
        """A copy where ``cleared`` vertices have empty rows and ``follow`` vertices move
        exactly with FP position ``follow_fp`` (on the axes where it is a control point).

        Used for rigid parts: eyeballs (rotated separately), teeth and tongue (follow the jaw).
        """
        n = self.vertex_count
        touched = np.zeros(n, dtype=np.bool_)
        touched[cleared] = True
        touched[follow] = True
        follow_u = np.unique(follow)
        tables = []
        for t in self.tables:
            rows = np.repeat(np.arange(n), t.row_lengths())
            keep = ~touched[rows]
            r, c = rows[keep], t.columns[keep]
            coef, w, d = t.coef[keep], t.weight[keep], t.distance[keep]
            if follow_fp is not None and follow_fp in t.control and follow_u.size:
                r = np.concatenate([r, follow_u])
                c = np.concatenate([c, np.full(follow_u.size, follow_fp, dtype=np.int64)])
                ones = np.ones(follow_u.size)
                coef = np.concatenate([coef, ones])
                w = np.concatenate([w, ones])
                d = np.concatenate([d, np.zeros(follow_u.size)])
            order = np.lexsort((c, r))
            indptr = np.zeros(n + 1, dtype=np.int64)
            np.cumsum(np.bincount(r, minlength=n), out=indptr[1:])
            tables.append(WeightTable(t.control, indptr, c[order], coef[order], w[order], d[order]))
        return Weights(
            n, self.fp_vertices, self.masks, self.params, tables, self.axis_table, self.timings
        )

    def apply(self, displacements: NDArray[np.floating]) -> NDArray[np.float64]:
        """Reference eq. (5) with scipy: (K, 3) FP displacements -> (V, 3) float64 deltas.

        The float64 check for the compiled kernel in :mod:`server.core.operator`.
        """
        d = np.asarray(displacements, dtype=np.float64)
        if d.shape != (self.fp_count, 3):
            raise WeightsError(f"FP displacements must be ({self.fp_count}, 3), got {d.shape}")
        out = np.zeros((self.vertex_count, 3))
        for axis in range(3):
            t = int(self.axis_table[axis])
            if t >= 0:
                m = self.tables[t].coef_matrix(self.fp_count)
                col = d[:, axis] * self.masks[:, axis]
                out[:, axis] = m @ col  # type: ignore[operator]
        return out


def _validate(
    vertices: NDArray[np.floating],
    triangles: NDArray[np.integer],
    fp_vertices: NDArray[np.integer],
    masks: NDArray[np.bool_] | None,
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
    verts = np.asarray(vertices, dtype=np.float64)
    if verts.ndim != 2 or verts.shape[1] != 3 or verts.shape[0] == 0:
        raise WeightsError(f"vertices must be a non-empty (V, 3) array, got shape {verts.shape}")
    if not np.all(np.isfinite(verts)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(verts), axis=1))[0])
        raise WeightsError(f"vertex {bad} has a non-finite coordinate {verts[bad].tolist()}")
    tri = np.asarray(triangles)
    if tri.ndim != 2 or tri.shape[1] != 3 or not np.issubdtype(tri.dtype, np.integer):
        raise WeightsError(f"triangles must be an (F, 3) integer array, got {tri.shape}")
    tri = tri.astype(np.int64)
    n = verts.shape[0]
    if tri.size and (tri.min() < 0 or tri.max() >= n):
        bad = int(np.flatnonzero((tri < 0).any(1) | (tri >= n).any(1))[0])
        raise WeightsError(
            f"triangle {bad} = {tri[bad].tolist()} references a vertex outside 0..{n - 1}"
        )
    fps = np.asarray(fp_vertices)
    if fps.ndim != 1 or not np.issubdtype(fps.dtype, np.integer):
        raise WeightsError(f"fp_vertices must be a (K,) integer array, got {fps.shape}")
    fps = fps.astype(np.int64)
    if fps.size and (fps.min() < 0 or fps.max() >= n):
        bad = int(np.flatnonzero((fps < 0) | (fps >= n))[0])
        raise WeightsError(
            f"feature point #{bad} is on vertex {int(fps[bad])}, outside the mesh's 0..{n - 1}"
        )
    uniq, counts = np.unique(fps, return_counts=True)
    if np.any(counts > 1):
        v = int(uniq[counts > 1][0])
        who = np.flatnonzero(fps == v).tolist()
        raise WeightsError(
            f"feature points #{who} share vertex {v}: each FP needs its own vertex (fix 9)"
        )
    m = np.ones((fps.size, 3), dtype=np.bool_) if masks is None else np.asarray(masks, bool)
    if m.shape != (fps.size, 3):
        raise WeightsError(f"masks must be ({fps.size}, 3) bool, got {m.shape}")
    return verts, tri, fps, m


def compute_weights(
    vertices: NDArray[np.floating],
    triangles: NDArray[np.integer],
    fp_vertices: NDArray[np.integer],
    masks: NDArray[np.bool_] | None = None,
    params: WeightParams | None = None,
    progress: ProgressFn | None = None,
) -> Weights:
    """Run the initialisation (§2, §4, §5) and return every table.

    Raises :class:`WeightsError` for unusable input (non-finite vertices, triangles or FPs out
    of range, two FPs on one vertex).
    """
    params = params or WeightParams()
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    verts, tri, fps, m = _validate(vertices, triangles, fp_vertices, masks)
    graph = edge_graph(verts, tri, unfolded=params.metric is Metric.UNFOLDED)
    timings["graph"] = time.perf_counter() - t0

    tables: list[WeightTable] = []
    keys: dict[tuple[int, ...], int] = {}
    axis_table = np.full(3, -1, dtype=np.int64)
    for axis in range(3):
        control = tuple(int(i) for i in np.flatnonzero(m[:, axis]))
        if not control:
            continue
        if control not in keys:
            keys[control] = len(tables)
            build = _two_scale_table if params.two_scale else _table
            tables.append(
                build(
                    verts,
                    graph,
                    fps,
                    np.asarray(control, dtype=np.int64),
                    params,
                    timings,
                    progress,
                )
            )
        axis_table[axis] = keys[control]
    timings["total"] = time.perf_counter() - t0
    return Weights(verts.shape[0], fps, m, params, tables, axis_table, timings)


def _table(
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
    d_i(P) per FP of the control set (the detail level of :func:`_two_scale_table`)."""
    n = verts.shape[0]
    src = fps[control]
    s_count = src.size
    t = time.perf_counter()

    # §2.1 regions and neighbours.
    vor = voronoi(graph, src)
    pairs, bound = region_adjacency(graph, vor, s_count)
    neighbours: list[list[int]] = [[] for _ in range(s_count)]
    limit = np.zeros(s_count)
    for (i, j), b in zip(pairs.tolist(), bound.tolist(), strict=True):
        neighbours[i].append(j)
        neighbours[j].append(i)
        limit[i] = max(limit[i], b)
        limit[j] = max(limit[j], b)
    timings["regions"] = timings.get("regions", 0.0) + time.perf_counter() - t

    t = time.perf_counter()
    rows_v: list[NDArray[np.int64]] = []
    rows_k: list[NDArray[np.int64]] = []
    rows_w: list[NDArray[np.float64]] = []
    rows_d: list[NDArray[np.float64]] = []
    t_dij = 0.0
    # One bounded Dijkstra per FP, each to its own radius: measured faster than batching
    # sources under a shared limit (1.8 s vs 2.3-3.0 s for 60 FPs at 1M vertices).
    for s in range(s_count):
        t1 = time.perf_counter()
        # Slight slack so a path of exactly `limit` (a neighbour FP) is not cut off.
        reach = float(limit[s]) * params.support_scale if support is None else float(support[s])
        lim = reach * (1.0 + 1e-9)
        d_s = distances_from(graph, src[s : s + 1], lim)[0]
        t_dij += time.perf_counter() - t1
        # A fixed support needs no neighbours (and its search may stop short of them).
        nb = np.asarray(sorted(neighbours[s]) if support is None else [], dtype=np.int64)
        d_nb = d_s[src[nb]] if nb.size else np.empty(0)
        if nb.size and not np.all(np.isfinite(d_nb)):  # cannot happen: limit >= bound
            raise WeightsError(f"internal: neighbour distance beyond the limit for FP #{s}")
        # Order neighbours by (d_ij, FP index): with the stable angle sort below, equal
        # angles go to the nearer neighbour, a rule that commutes with mirroring (the
        # index alone would not: mirror images swap index order).
        by_distance = np.lexsort((nb, d_nb))
        nb, d_nb = nb[by_distance], d_nb[by_distance]
        lim_s = lim
        while True:
            fixed = None if support is None else float(support[s])
            picked = _influence(verts, graph, src, s, nb, d_s, d_nb, params, fixed)
            if picked is None or params.mode is not Mode.FAITHFUL or not np.isfinite(lim_s):
                break
            # Faithful 1-neighbour d = d12/cos is unbounded: widen until nothing passes at
            # the edge of the searched disc.
            if not _touches_frontier(graph, picked[0], d_s):
                break
            lim_s = lim_s * 2.0 if lim_s * 2.0 < _graph_diameter_bound(graph) else np.inf
            t1 = time.perf_counter()
            d_s = distances_from(graph, src[s : s + 1], lim_s)[0]
            t_dij += time.perf_counter() - t1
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
    table = _assemble(n, src, control, params, rows_v, rows_k, rows_w, rows_d)
    timings["assemble"] = timings.get("assemble", 0.0) + time.perf_counter() - t
    return table


def _neighbour_spacing(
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


def _two_scale_table(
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
    nn1, nn2, far = _neighbour_spacing(graph, src)
    finite = nn1[np.isfinite(nn1)]
    coarse = np.zeros(src.size, dtype=np.bool_)
    if finite.size:
        coarse = nn1 >= COARSE_SPACING_RATIO * float(np.median(finite))
    timings["spacing"] = timings.get("spacing", 0.0) + time.perf_counter() - t
    if coarse.sum() < 2 or coarse.all():
        return _table(verts, graph, fps, control, params, timings, progress)
    coarse_tab = _table(verts, graph, fps, control[coarse], params, timings, progress)
    # Never beyond the farthest neighbour (robust's cap, fix 4): a bump, not a new reach.
    support = np.minimum(DETAIL_SUPPORT_RATIO * nn2, far)
    support = np.where(np.isfinite(support), support, 0.0)
    detail_tab = _table(verts, graph, fps, control, params, timings, progress, support)
    t = time.perf_counter()
    table = _combine_levels(src, control, int(fps.size), coarse_tab, detail_tab)
    timings["assemble"] = timings.get("assemble", 0.0) + time.perf_counter() - t
    return table


def _combine_levels(
    src: NDArray[np.int64],
    control: NDArray[np.int64],
    k: int,
    coarse: WeightTable,
    detail: WeightTable,
) -> WeightTable:
    """The table of C + F (I - C[fp rows]) (see :func:`_two_scale_table`)."""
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


def _graph_diameter_bound(graph: EdgeGraph) -> float:
    return float(graph.lengths.sum())


def _touches_frontier(
    graph: EdgeGraph, picked: NDArray[np.int64], d_s: NDArray[np.float64]
) -> bool:
    """True if a picked vertex has a mesh neighbour the bounded search did not reach."""
    ptr, idx = graph.indptr, graph.indices
    starts, ends = ptr[picked], ptr[picked + 1]
    lens = ends - starts
    if lens.sum() == 0:
        return False
    flat = np.repeat(starts - np.cumsum(lens) + lens, lens) + np.arange(lens.sum())
    return bool(np.any(~np.isfinite(d_s[idx[flat]])))


_MODE_CODE = {Mode.FAITHFUL: 0, Mode.ROBUST: 1, Mode.CONTINUOUS: 2}


def _influence(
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
    _limit_distance_jit(
        verts,
        reached,
        int(origin),
        np.ascontiguousarray(verts[src[nb]]),
        d_nb,
        _MODE_CODE[params.mode],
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
    keep = _component_with(graph, origin, cand)
    sel = np.flatnonzero(inside)[keep]
    v = reached[sel]
    w = np.sin(0.5 * math.pi * (1.0 - d_p[sel] / d[sel]))
    return v, w, d_p[sel]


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


_limit_distance_jit = numba.njit(cache=True, nogil=True)(_limit_distance_py)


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


def _component_with(graph: EdgeGraph, origin: int, cand: NDArray[np.int64]) -> NDArray[np.bool_]:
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


def _assemble(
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
