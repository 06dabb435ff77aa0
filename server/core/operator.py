"""The per-frame map from a 68-FAP vector to (V, 3) vertex deltas, and its compiled kernel.

A frame is two linear steps (docs/ALGORITHM.md §3):

    fp_disp (3K,)  = A (3K x 68) . clamp(fap_values)   FAPU folded into A; row 3k + axis
    delta_P (3,)   = sum_p  w[P, p] * fp_disp[idx[P, p]] (per axis)

The second step runs on a padded ELL layout (``W`` slots per vertex, a uint8 FP index and a
float32 weight per slot, or three weights when the axes have different control sets) compiled
with numba. It is memory-bound: per vertex it reads W x 5 bytes of operator (W x 13 per-axis)
and writes 12 bytes of output. scipy's CSR product on the same weights is the float64 check.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from protocol.faps import FAPS, Fapu
from protocol.feature_points import FeaturePoint
from protocol.semantics import FapSemantics, fap_rows, standard_semantics
from server.core.fdp.raw import FdpLink
from server.core.geodesic import unique_int
from server.core.weights.tables import Weights
from server.errors import FdpError, WeightsError

MAX_FEATURE_POINTS = 255
"""FP indices must fit in uint8 (the MPEG-4 set has 84 points)."""


def fap_matrix(
    feature_points: Sequence[FeaturePoint],
    fapu: dict[Fapu, float],
    *,
    links: Mapping[FeaturePoint, FdpLink] | None = None,
    masks: NDArray[np.bool_] | None = None,
    semantics: FapSemantics | None = None,
) -> NDArray[np.float64]:
    """A (3K, 68) float64: FAP values (FAP units) -> FP displacements (mesh units).

    Row ``3 k + axis`` is FP ``feature_points[k]`` along x/y/z. ``semantics`` (default: the
    standard one) says what each FAP does (:mod:`protocol.semantics`): under the standard
    semantics translation FAP n moves its FP along ``sign x axis`` by ``value x fapu[unit]``
    (``fapu`` holds FAPU0/1024 per unit); a calibrated semantics moves many FPs in 3-D, each
    coefficient times the FAP's unit. FAPs whose FP is not on this face, rotations, and pupil
    scaling get zero columns.

    ``masks`` (K, 3) bool: an FP is a control point only along its masked axes
    (docs/ALGORITHM.md §4), so its rows on the other axes are zero. ``links`` (follower ->
    :class:`FdpLink`): then ``row(follower, a) += factor[a] x row(leader, a)``, where the
    leader's rows are what its own FAPs and mask give it (one level: links never feed each
    other), except for followers whose whole motion a calibrated semantics gives. Both points
    must be in ``feature_points`` (FdpError otherwise; :class:`~server.core.fdp.model.Fdp`
    guarantees it).
    """
    pos = {fp: k for k, fp in enumerate(feature_points)}
    if masks is not None:
        masks = np.asarray(masks, dtype=np.bool_)
        if masks.shape != (len(feature_points), 3):
            raise WeightsError(f"masks must be ({len(feature_points)}, 3) bool, got {masks.shape}")
    for follower, link in (links or {}).items():
        missing = [k for k in (follower, link.leader) if k not in pos]
        if missing:
            raise FdpError(
                f"link {follower} -> {link.leader}: feature point {missing[0]} is not on "
                "this face; link two feature points that are on the mesh"
            )
        if link.leader in (links or {}):
            raise FdpError(
                f"link {follower} -> {link.leader}: {link.leader} itself follows "
                f"{(links or {})[link.leader].leader}; links are one level deep"
            )
    pairs = {f: (link.leader, link.factor) for f, link in (links or {}).items()}
    return fap_rows(
        semantics or standard_semantics(), feature_points, fapu, links=pairs, masks=masks
    )


UNIDIRECTIONAL: NDArray[np.bool_] = np.array([f.unidirectional for f in FAPS], dtype=np.bool_)
"""(68,) bool: FAPs that only move in their positive direction (clamped at 0)."""


def _ell_shared_py(
    idx: NDArray[np.uint8],
    w: NDArray[np.float32],
    disp: NDArray[np.float32],
    out: NDArray[np.float32],
) -> None:
    n, p = idx.shape
    for v in range(n):
        x = np.float32(0.0)
        y = np.float32(0.0)
        z = np.float32(0.0)
        for j in range(p):
            k = idx[v, j]
            c = w[v, j]
            x += c * disp[k, 0]
            y += c * disp[k, 1]
            z += c * disp[k, 2]
        out[v, 0] = x
        out[v, 1] = y
        out[v, 2] = z


def _ell_axes_py(
    idx: NDArray[np.uint8],
    w: NDArray[np.float32],
    disp: NDArray[np.float32],
    out: NDArray[np.float32],
) -> None:
    n, p = idx.shape
    for v in range(n):
        x = np.float32(0.0)
        y = np.float32(0.0)
        z = np.float32(0.0)
        for j in range(p):
            k = idx[v, j]
            x += w[v, j, 0] * disp[k, 0]
            y += w[v, j, 1] * disp[k, 1]
            z += w[v, j, 2] * disp[k, 2]
        out[v, 0] = x
        out[v, 1] = y
        out[v, 2] = z


def _ell_shared_rot_py(
    idx: NDArray[np.uint8],
    w: NDArray[np.float32],
    disp: NDArray[np.float32],
    neutral: NDArray[np.float32],
    rot: NDArray[np.float32],
    pivot: NDArray[np.float32],
    out: NDArray[np.float32],
) -> None:
    # The shared kernel with the head rotation fused in: one pass instead of two.
    n, p = idx.shape
    for v in range(n):
        x = np.float32(0.0)
        y = np.float32(0.0)
        z = np.float32(0.0)
        for j in range(p):
            k = idx[v, j]
            c = w[v, j]
            x += c * disp[k, 0]
            y += c * disp[k, 1]
            z += c * disp[k, 2]
        qx = neutral[v, 0] - pivot[0]
        qy = neutral[v, 1] - pivot[1]
        qz = neutral[v, 2] - pivot[2]
        px, py, pz = qx + x, qy + y, qz + z
        out[v, 0] = rot[0, 0] * px + rot[0, 1] * py + rot[0, 2] * pz - qx
        out[v, 1] = rot[1, 0] * px + rot[1, 1] * py + rot[1, 2] * pz - qy
        out[v, 2] = rot[2, 0] * px + rot[2, 1] * py + rot[2, 2] * pz - qz


def _rotate_py(
    neutral: NDArray[np.float32],
    out: NDArray[np.float32],
    rot: NDArray[np.float32],
    pivot: NDArray[np.float32],
) -> None:
    # out <- R (n + out - pivot) + pivot - n, i.e. the displacement after a rigid rotation.
    for v in range(neutral.shape[0]):
        qx = neutral[v, 0] - pivot[0]
        qy = neutral[v, 1] - pivot[1]
        qz = neutral[v, 2] - pivot[2]
        px = qx + out[v, 0]
        py = qy + out[v, 1]
        pz = qz + out[v, 2]
        out[v, 0] = rot[0, 0] * px + rot[0, 1] * py + rot[0, 2] * pz - qx
        out[v, 1] = rot[1, 0] * px + rot[1, 1] * py + rot[1, 2] * pz - qy
        out[v, 2] = rot[2, 0] * px + rot[2, 1] * py + rot[2, 2] * pz - qz


def _fp_disp_py(
    values: NDArray[np.float32],
    a: NDArray[np.float32],
    unidirectional: NDArray[np.bool_],
    out: NDArray[np.float32],
) -> None:
    # out (3K,) <- A @ values, with unidirectional FAPs clamped at 0; skips zero FAPs (a frame
    # usually carries a handful of non-zero values).
    rows = a.shape[0]
    for r in range(rows):
        out[r] = np.float32(0.0)
    for n in range(values.shape[0]):
        x = values[n]
        if unidirectional[n] and x < 0:
            x = np.float32(0.0)
        if x != 0:
            for r in range(rows):
                out[r] += a[r, n] * x


def _any_nonzero_py(values: NDArray[np.float32], indices: NDArray[np.int64]) -> bool:
    # An explicit loop: numba compiles no generator expressions.
    for i in indices:  # noqa: SIM110
        if values[i] != 0:
            return True
    return False


# fastmath lets LLVM vectorise the float32 accumulations; nogil lets a server thread pool run
# frames of different faces side by side. parallel stays off: two shared cores.
_ell_shared = numba.njit(cache=True, fastmath=True, nogil=True, boundscheck=False)(_ell_shared_py)
_ell_axes = numba.njit(cache=True, fastmath=True, nogil=True, boundscheck=False)(_ell_axes_py)
_rotate = numba.njit(cache=True, fastmath=True, nogil=True, boundscheck=False)(_rotate_py)
_ell_shared_rot = numba.njit(cache=True, fastmath=True, nogil=True, boundscheck=False)(
    _ell_shared_rot_py
)
_fp_disp = numba.njit(cache=True, nogil=True)(_fp_disp_py)
_any_nonzero_jit = numba.njit(cache=True, nogil=True)(_any_nonzero_py)


def any_nonzero(values: NDArray[np.float32], indices: NDArray[np.int64]) -> bool:
    """True if any ``values[indices]`` is non-zero (a few hundred ns, no temporaries)."""
    return bool(_any_nonzero_jit(values, indices))


def rotate_displacements(
    neutral: NDArray[np.float32],
    out: NDArray[np.float32],
    rotation: NDArray[np.floating],
    pivot: NDArray[np.floating],
    vertices: NDArray[np.int64] | None = None,
) -> None:
    """In place: ``out`` (V, 3) float32 deltas become the deltas after rotating about ``pivot``.

    ``rotation`` (3, 3), ``pivot`` (3,) mesh units. With ``vertices`` only those rows change.
    """
    rot = np.ascontiguousarray(rotation, dtype=np.float32)
    piv = np.ascontiguousarray(pivot, dtype=np.float32)
    if vertices is None:
        _rotate(neutral, out, rot, piv)
        return
    sub_n = neutral[vertices]
    sub = out[vertices]
    _rotate(sub_n, sub, rot, piv)
    out[vertices] = sub


@dataclass(frozen=True, slots=True)
class Ell:
    """Padded ELL weights, the layout of the ``compact_operator`` wire message.

    Attributes:
        indices: (V, W) uint8 FP position (0..K-1) per slot; padding slots have index 0.
        weights: (V, W) float32 when all three axes share one control set, else (V, W, 3)
            float32 per-axis weights over the union of the axes' columns. Padding weighs 0.
    """

    indices: NDArray[np.uint8]
    weights: NDArray[np.float32]

    @property
    def shared(self) -> bool:
        return self.weights.ndim == 2

    @property
    def width(self) -> int:
        return int(self.indices.shape[1])

    @property
    def nbytes(self) -> int:
        return int(self.indices.nbytes + self.weights.nbytes)


def build_ell(weights: Weights) -> Ell:
    """Lay the eq. (5) coefficients out as padded ELL (see :class:`Ell`)."""
    if weights.fp_count > MAX_FEATURE_POINTS:
        raise WeightsError(
            f"{weights.fp_count} feature points: the kernel's uint8 indices allow at most "
            f"{MAX_FEATURE_POINTS}"
        )
    n, k = weights.vertex_count, weights.fp_count
    if weights.shared:
        t = weights.tables[int(weights.axis_table[0])]
        rows = np.repeat(np.arange(n), t.row_lengths())
        return _pad(n, rows, t.columns, t.coef[:, None])
    rows_l, cols_l, axis_l, coef_l = [], [], [], []
    for axis in range(3):
        ti = int(weights.axis_table[axis])
        if ti < 0:
            continue
        t = weights.tables[ti]
        rows_l.append(np.repeat(np.arange(n), t.row_lengths()))
        cols_l.append(t.columns)
        axis_l.append(np.full(t.columns.size, axis))
        coef_l.append(t.coef)
    rows = np.concatenate(rows_l) if rows_l else np.empty(0, np.int64)
    cols = np.concatenate(cols_l) if cols_l else np.empty(0, np.int64)
    axes = np.concatenate(axis_l) if axis_l else np.empty(0, np.int64)
    coef = np.concatenate(coef_l) if coef_l else np.empty(0)
    flat = rows * k + cols
    key = unique_int(flat)
    inverse = np.searchsorted(key, flat)
    per_axis = np.zeros((key.size, 3))
    np.add.at(per_axis, (inverse, axes), coef)
    return _pad(n, key // k, key % k, per_axis, per_axis_out=True)


def _pad(
    n: int,
    rows: NDArray[np.int64],
    cols: NDArray[np.int64],
    coef: NDArray[np.float64],
    per_axis_out: bool = False,
) -> Ell:
    """ELL from COO entries sorted by (row, col); ``coef`` is (nnz, 1) or (nnz, 3)."""
    lens = np.bincount(rows, minlength=n)
    width = max(int(lens.max(initial=0)), 1)
    starts = np.zeros(n, dtype=np.int64)
    np.cumsum(lens[:-1], out=starts[1:])
    slot = np.arange(rows.size) - starts[rows]
    idx = np.zeros((n, width), dtype=np.uint8)
    idx[rows, slot] = cols.astype(np.uint8)
    if per_axis_out:
        w3 = np.zeros((n, width, 3), dtype=np.float32)
        w3[rows, slot, :] = coef
        return Ell(idx, w3)
    w = np.zeros((n, width), dtype=np.float32)
    w[rows, slot] = coef[:, 0]
    return Ell(idx, w)


class DeformOperator:
    """FAP vector -> (V, 3) float32 vertex deltas, allocation-free in V on the hot path.

    Thread-safe: per-call scratch is (68,) and (K, 3), never (V, ...).

    Args:
        weights: the face's :class:`~server.core.weights.tables.Weights`.
        feature_points: the K FP labels, in the same order as ``weights.fp_vertices``.
        fapu: unit per FAPU (FAPU0 / 1024; AU = 1e-5). FAPs whose unit is missing are ignored.
        links: the FDP's FP links (follower -> :class:`~server.core.fdp.raw.FdpLink`), folded
            into the FAP matrix; the weights do not depend on them.
        semantics: what each FAP does to the FPs (:mod:`protocol.semantics`), folded into
            the FAP matrix; default the standard semantics.
    """

    def __init__(
        self,
        weights: Weights,
        feature_points: Sequence[FeaturePoint],
        fapu: dict[Fapu, float],
        *,
        links: Mapping[FeaturePoint, FdpLink] | None = None,
        semantics: FapSemantics | None = None,
    ) -> None:
        if len(feature_points) != weights.fp_count:
            raise WeightsError(
                f"{len(feature_points)} feature point labels for {weights.fp_count} FP vertices"
            )
        self.weights = weights
        self.feature_points = tuple(feature_points)
        self.vertex_count = weights.vertex_count
        # An FP that is not a control point on an axis is an ordinary vertex there
        # (docs/ALGORITHM.md §4): FAPs cannot move it along that axis, directly or through a link.
        self.semantics = semantics or standard_semantics()
        a = fap_matrix(
            self.feature_points, fapu, links=links, masks=weights.masks, semantics=self.semantics
        )
        self.fap_matrix: NDArray[np.float32] = np.ascontiguousarray(a, dtype=np.float32)
        self._fap_matrix64 = a
        self.ell = build_ell(weights)

    @property
    def fp_count(self) -> int:
        return len(self.feature_points)

    @property
    def bytes_per_frame(self) -> int:
        """Bytes the ELL kernel reads and writes for one frame (its memory-traffic bound)."""
        return self.ell.nbytes + self.vertex_count * 3 * 4 + self.fp_count * 3 * 4

    def fp_displacements(
        self, fap_values: NDArray[np.float32], out: NDArray[np.float32] | None = None
    ) -> NDArray[np.float32]:
        """(K, 3) float32 FP displacements (mesh units) for a (68,) FAP vector.

        Unidirectional FAPs are clamped at 0 first.
        """
        vals = np.ascontiguousarray(fap_values, dtype=np.float32)
        if out is None:
            out = np.empty((self.fp_count, 3), dtype=np.float32)
        _fp_disp(vals, self.fap_matrix, UNIDIRECTIONAL, out.reshape(-1))
        return out

    def apply_fp(self, fp_disp: NDArray[np.float32], out: NDArray[np.float32]) -> None:
        """``out`` (V, 3) float32 <- deltas for (K, 3) float32 FP displacements."""
        disp = np.ascontiguousarray(fp_disp, dtype=np.float32)
        if self.ell.shared:
            _ell_shared(self.ell.indices, self.ell.weights, disp, out)
        else:
            _ell_axes(self.ell.indices, self.ell.weights, disp, out)

    def apply_fp_rotated(
        self,
        fp_disp: NDArray[np.float32],
        out: NDArray[np.float32],
        neutral: NDArray[np.float32],
        rotation: NDArray[np.floating],
        pivot: NDArray[np.floating],
    ) -> None:
        """Like :meth:`apply_fp`, then rotate every vertex about ``pivot`` (one fused pass
        when the axes share weights): ``out = R (neutral + delta - pivot) + pivot - neutral``."""
        disp = np.ascontiguousarray(fp_disp, dtype=np.float32)
        rot = np.ascontiguousarray(rotation, dtype=np.float32)
        piv = np.ascontiguousarray(pivot, dtype=np.float32)
        if self.ell.shared:
            _ell_shared_rot(self.ell.indices, self.ell.weights, disp, neutral, rot, piv, out)
        else:
            _ell_axes(self.ell.indices, self.ell.weights, disp, out)
            _rotate(neutral, out, rot, piv)

    def apply(self, fap_values: NDArray[np.float32], out: NDArray[np.float32]) -> None:
        """``out`` (V, 3) float32 <- deltas for a (68,) float32 FAP vector."""
        self.apply_fp(self.fp_displacements(fap_values), out)

    def apply_reference(self, fap_values: NDArray[np.floating]) -> NDArray[np.float64]:
        """The same frame in float64 through scipy (for checking the kernel)."""
        vals = np.asarray(fap_values, dtype=np.float64).copy()
        vals[UNIDIRECTIONAL] = np.maximum(vals[UNIDIRECTIONAL], 0.0)
        disp = (self._fap_matrix64 @ vals).reshape(-1, 3)
        return self.weights.apply(disp)
