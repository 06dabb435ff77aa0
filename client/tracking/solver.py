"""Bounded least squares for FAPs: the values whose deformation best matches what was tracked.

Given a linear model ``B`` ((M, 68): the displacement of M tracked coordinates per FAP unit,
:mod:`client.tracking.landmark_model`) and the tracked displacements ``y`` (M,), the FAPs are
(docs/TRACKING.md §10.3)::

    f = argmin |B f − y|² + ρ Σ_n G_nn f_n²     with lo_n ≤ f_n ≤ hi_n

over the FAPs the model can move (``B``'s non-zero columns); G = BᵀB. The ridge ρ is relative
to each FAP's own curvature, so it does not depend on the FAP's unit; it keeps FAPs the
landmarks hardly tell apart (inner and outer lip twins) from trading large opposite values.
The bounds are each FAP's standard range (docs/FAP.md), unidirectional FAPs (open_jaw,
thrust_jaw, lift_cheek) from 0.

The solver starts from the unbounded solution clipped to the bounds and runs a fixed number of
projected coordinate-descent sweeps on the normal equations (exact for a strictly convex
quadratic with box constraints, and the same arithmetic in the browser's tracker,
``client/web/src/capture/modelfit.js``). Many frames are solved at once, vectorised over
frames. An optional causal smoothing (:func:`smooth`) follows the solve.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from client.errors import TrackingError
from protocol.faps import FAPS, NUM_FAPS

Array = NDArray[np.float64]

RIDGE = 1e-3
"""ρ: measured on the capture bench (BENCHMARKS.md), 1e-4 and 1e-3 give the same motion
captured; 1e-2 loses 0.004 of it."""

SWEEPS = 40
"""Projected coordinate-descent sweeps after the clipped unbounded start."""

MIN_COLUMN = 1e-12
"""A FAP whose column energy is below this fraction of the largest is not solved (stays 0)."""


def fap_bounds() -> Array:
    """(68, 2) each FAP's standard range, from 0 for the unidirectional ones."""
    out = np.array([f.value_range for f in FAPS], dtype=np.float64)
    for f in FAPS:
        if f.unidirectional:
            out[f.index, 0] = 0.0
    return out


class FapSolver:
    """Bounded least-squares FAPs for a fixed model (module doc).

    Args:
        basis: (M, 68) displacement of each tracked coordinate per FAP unit.
        faps: FAP numbers that may be non-zero (default: every FAP with a non-zero column).
        ridge: ρ.
        bounds: (68, 2) lower and upper bounds (default :func:`fap_bounds`).

    Attributes:
        faps: the FAP numbers solved, ascending.
    """

    def __init__(
        self,
        basis: Array,
        *,
        faps: Sequence[int] | None = None,
        ridge: float = RIDGE,
        bounds: Array | None = None,
    ) -> None:
        b = np.asarray(basis, dtype=np.float64)
        if b.ndim != 2 or b.shape[1] != NUM_FAPS:
            raise TrackingError(f"the model must be (M, {NUM_FAPS}), got {b.shape}")
        energy = np.einsum("mn,mn->n", b, b)
        top = float(energy.max(initial=0.0))
        usable = energy > MIN_COLUMN * top if top > 0 else np.zeros(NUM_FAPS, dtype=np.bool_)
        if faps is not None:
            chosen = np.zeros(NUM_FAPS, dtype=np.bool_)
            chosen[[n - 1 for n in faps]] = True
            usable &= chosen
        self.columns = np.flatnonzero(usable)
        self.faps = tuple(int(c) + 1 for c in self.columns)
        self.basis = np.ascontiguousarray(b[:, self.columns])
        g = self.basis.T @ self.basis
        g[np.diag_indices_from(g)] *= 1.0 + ridge
        self.gram = g
        lim = fap_bounds() if bounds is None else np.asarray(bounds, dtype=np.float64)
        self.lo = lim[self.columns, 0].copy()
        self.hi = lim[self.columns, 1].copy()
        self._inverse = np.linalg.inv(g) if len(self.columns) else np.zeros((0, 0))

    def solve(self, targets: Array) -> Array:
        """(T, 68) FAPs for (T, M) targets (one (M,) target gives (68,)); NaN rows -> NaN."""
        y = np.asarray(targets, dtype=np.float64)
        single = y.ndim == 1
        y2 = y[None, :] if single else y
        if y2.shape[1] != self.basis.shape[0]:
            raise TrackingError(
                f"targets have {y2.shape[1]} coordinates, the model {self.basis.shape[0]}"
            )
        out = np.full((len(y2), NUM_FAPS), np.nan)
        ok = np.all(np.isfinite(y2), axis=1)
        out[ok] = 0.0
        if len(self.columns) and ok.any():
            out[np.ix_(ok, self.columns)] = self._solve(y2[ok])
        return out[0] if single else out

    def _solve(self, y: Array) -> Array:
        h = y @ self.basis
        f = np.clip(h @ self._inverse.T, self.lo, self.hi)
        g = self.gram
        diag = np.diag(g)
        for _ in range(SWEEPS):
            for j in range(len(diag)):
                step = (f @ g[:, j] - h[:, j]) / diag[j]
                f[:, j] = np.clip(f[:, j] - step, self.lo[j], self.hi[j])
        return f

    def residual(self, targets: Array, faps: Array) -> Array:
        """(T,) RMS of ``targets − B f`` per frame (capture units)."""
        y = np.atleast_2d(np.asarray(targets, dtype=np.float64))
        f = np.atleast_2d(np.asarray(faps, dtype=np.float64))[:, self.columns]
        r = y - f @ self.basis.T
        return np.asarray(np.sqrt(np.mean(r * r, axis=1)))


def smooth(values: Array, times: Array, seconds: float) -> Array:
    """(T, 68) FAPs after a causal exponential smoothing of time constant ``seconds``.

    Each frame moves towards its own value by ``1 − exp(−Δt / seconds)`` of the gap, so a
    dropped frame (a longer Δt) catches up more; 0 returns ``values`` unchanged. NaN rows (no
    face) are left as they are and skipped.
    """
    if seconds < 0 or not math.isfinite(seconds):
        raise TrackingError(f"smoothing {seconds} s must be a finite time >= 0")
    out = np.array(values, dtype=np.float64)
    if seconds == 0 or len(out) == 0:
        return out
    last: Array | None = None
    last_t = 0.0
    for i in range(len(out)):
        if not np.all(np.isfinite(out[i])):
            continue
        if last is not None:
            alpha = 1.0 - math.exp(-max(0.0, float(times[i]) - last_t) / seconds)
            out[i] = last + alpha * (out[i] - last)
        last, last_t = out[i], float(times[i])
    return out
