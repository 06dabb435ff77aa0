"""The result of the initialisation: one sparse table of eq. (5) coefficients per control set.

A frame is ``delta_P = sum_i c_iP D_i`` per axis (docs/ALGORITHM.md §3), with one
:class:`WeightTable` per distinct per-axis control set (§4). :meth:`Weights.apply` is the float64
reference of the compiled per-frame kernel in :mod:`server.core.operator`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from server.core.weights.params import WeightParams
from server.errors import WeightsError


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
