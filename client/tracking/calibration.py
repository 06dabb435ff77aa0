"""Fitting a FAP semantics on real takes: ``facecast calibrate`` (docs/TRACKING.md §11).

The unknowns are the coefficients ``c[p, a, n]`` of a semantics (:mod:`protocol.semantics`) over
the demo face's feature points. A take's landmarks, head motion taken out
(:mod:`client.tracking.landmarks`), are modelled as ``Δ ≈ W · (c ⊙ u) · f``: W the server's
weights at the landmarks, u the performer's FAP units, f the FAPs the tracker chooses under c
(:class:`~client.tracking.solver.FapSolver`). The fit alternates, from the base semantics
(standard by default):

1. **FAPs**: each frame's FAPs by the bounded least squares of the tracker, under the current c;
2. **coefficients**: with those FAPs fixed, c minimises, over every take and frame,
   ``Σ w_t |Δ_t − W (c ⊙ u) f_t|² + λ |c − c_base|²``, a linear least-squares problem per axis
   (normal equations ``(Fᵀ diag(w) F) ⊗ (Wᵀ W)``), over the entries the prior allows
   (:func:`~client.tracking.calibration_prior.support`), each take also entering mirrored, so the
   result is mirror-symmetric.

The shrinkage λ pulls every coefficient toward the base: a FAP the takes rarely move keeps its
standard meaning, and with little data the whole fit stays standard. Frames are weighted by
confidence and robustly: ``w_t = confidence_t / (1 + (r_t / (k · median r))²)`` (Cauchy) with r_t
the frame's residual, so extreme or occluded frames (a hand over the mouth, a mistracked frame)
cannot drive the fit; confidence falls with the head's turn away from the camera (MediaPipe
guesses the hidden side) and with the head fit's residual (a tracking glitch).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from client.errors import TrackingError
from client.tracking.calibration_prior import fap_mirror, point_mirror, support
from client.tracking.landmark_model import LandmarkModel, landmark_model
from client.tracking.landmarks import LandmarkTake
from client.tracking.solver import FapSolver
from protocol.faps import DISTANCE_FAPUS, NUM_FAPS, Fapu
from protocol.semantics import FapSemantics, fap_rows, fap_units, standard_semantics

Array = NDArray[np.float64]
Progress = Callable[[str], None]


@dataclass(frozen=True, slots=True)
class CalibrationParams:
    """The fit's settings (module doc); the defaults were chosen by leave-one-take-out on the
    shipped takes (``facecast bench capture``, BENCHMARKS.md)."""

    shrinkage: float = 0.3
    """λ, for displacements measured in ES0 of each take (leave-one-take-out on the six fit
    takes: 0.01 .. 1 within 0.005 of each other, 3 loses 0.01)."""
    iterations: int = 16
    """Alternations (leave-one-take-out: 2 → 0.664, 4 → 0.671, 8 → 0.677, 16 → 0.681)."""
    robust: float = 2.0
    """k of the Cauchy weights (in medians of the frame residuals); 0 turns them off."""
    turn_degrees: float = 30.0
    """Head turn (from the neutral pose) at which a frame's confidence halves."""
    mirror: bool = True


@dataclass(frozen=True, slots=True)
class CalibrationTake:
    """One take ready for the fit.

    Attributes:
        name: what the provenance calls it.
        displacements: (T, V, 3) landmark displacements in ES0 of the take (frames with a face).
        units: (68,) the take's FAP units in ES0 (NaN where not measured).
        confidence: (T,) in (0, 1].
    """

    name: str
    displacements: Array
    units: Array
    confidence: Array


def _turn(take: LandmarkTake) -> Array:
    out = np.zeros(len(take.poses))
    for f, pose in enumerate(take.poses):
        if pose is not None:
            r = take.r0 @ pose.rotation @ take.r0.T
            out[f] = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(r) - 1.0) / 2.0))))
    return out


def calibration_take(
    name: str, take: LandmarkTake, params: CalibrationParams | None = None
) -> CalibrationTake:
    """A :class:`~client.tracking.landmarks.LandmarkTake` normalised for the fit."""
    params = params or CalibrationParams()
    es0 = take.fapu.fapu0.get(Fapu.ES)
    if es0 is None or not es0 > 0:
        raise TrackingError(f"{name}: ES0 was not measured on the neutral frame")
    ok = np.array([p is not None for p in take.poses])
    units = fap_units({u: v / 1024.0 for u, v in take.fapu.fapu0.items()}) / es0
    turn = _turn(take)[ok]
    rms = take.fit_rms[ok]
    typical = float(np.median(rms[rms > 0])) if np.any(rms > 0) else 1.0
    confidence = 1.0 / (1.0 + (turn / params.turn_degrees) ** 2)
    confidence /= 1.0 + (rms / (3.0 * typical)) ** 2
    return CalibrationTake(name, take.displacements[ok] / es0, units, confidence)


def base_coefficients(semantics: FapSemantics, model: LandmarkModel) -> Array:
    """(K, 3, 68) ``semantics`` as the server plays it on the demo face's K feature points
    (links folded in), in FAPU: the fit's starting point and prior."""
    ones = dict.fromkeys(DISTANCE_FAPUS, 1.0)
    rows = fap_rows(semantics, model.feature_points, ones, links=model.links)
    return rows.reshape(len(model.feature_points), 3, NUM_FAPS)


class _Fit:
    """The alternating fit's state over fixed takes (module doc)."""

    def __init__(
        self, takes: Sequence[CalibrationTake], params: CalibrationParams, model: LandmarkModel
    ) -> None:
        self.takes, self.params, self.model = takes, params, model
        self.allowed = support(model.feature_points)
        self.columns = np.flatnonzero(self.allowed.any(axis=0))
        self.wtw = model.weights.T @ model.weights
        self.landmark_mirror = model.mirror()
        fm, self.parity = fap_mirror()
        pos = {int(c): i for i, c in enumerate(self.columns)}
        self.column_mirror = np.array([pos[int(fm[c])] for c in self.columns])
        point_mirror(model.feature_points)  # every point has its mirror image

    def faps(self, coef: Array, take: CalibrationTake) -> Array:
        """(T, C) the tracker's FAPs (over ``columns``) under ``coef``, in the take's units."""
        scaled = coef * np.nan_to_num(take.units)[None, None, :]
        basis = np.einsum("vk,kan->van", self.model.weights, scaled).reshape(-1, NUM_FAPS)
        solver = FapSolver(basis, faps=[int(c) + 1 for c in self.columns])
        values = solver.solve(take.displacements.reshape(len(take.displacements), -1))
        return np.asarray(values[:, self.columns])

    def weights(self, coef: Array, take: CalibrationTake, f: Array) -> Array:
        scaled = coef[:, :, self.columns] * np.nan_to_num(take.units[self.columns])
        basis = np.einsum("vk,kan->van", self.model.weights, scaled).reshape(-1, f.shape[1])
        y = take.displacements.reshape(len(f), -1)
        r = np.sqrt(np.mean((y - f @ basis.T) ** 2, axis=1))
        if not self.params.robust:
            return take.confidence
        scale = self.params.robust * float(np.median(r)) or 1.0
        return np.asarray(take.confidence / (1.0 + (r / scale) ** 2))

    def coefficients(self, coef: Array, base: Array) -> Array:
        """One coefficient step (module doc, step 2). The support is the same on every axis,
        so one normal matrix serves the three; it is built over the free entries only."""
        k, c = len(self.model.feature_points), len(self.columns)
        free = self.allowed[:, self.columns].T.reshape(-1)  # entry n * K + k
        fn, fk = np.divmod(np.flatnonzero(free), k)
        wtw = self.wtw[np.ix_(fk, fk)]
        normal = np.zeros((fn.size, fn.size))
        rhs = np.zeros((3, k, c))
        for take in self.takes:
            f = self.faps(coef, take)
            w = self.weights(coef, take, f)
            fu = f * np.nan_to_num(take.units[self.columns])
            variants = [(take.displacements, fu)]
            if self.params.mirror:
                flipped = take.displacements[:, self.landmark_mirror] * np.array([-1.0, 1, 1])
                variants.append((flipped, fu[:, self.column_mirror] * self.parity[self.columns]))
            for y, g in variants:
                gwg = (g * w[:, None]).T @ g
                normal += gwg[np.ix_(fn, fn)] * wtw
                for a in range(3):
                    rhs[a] += self.model.weights.T @ (y[:, :, a] * w[:, None]).T @ g
        out = base.copy()
        lam = self.params.shrinkage
        system = normal + lam * np.eye(fn.size)
        for a in range(3):
            prior = base[:, a, self.columns].T.reshape(-1)
            x = np.linalg.solve(system, rhs[a].T.reshape(-1)[free] + lam * prior[free])
            full = prior.copy()
            full[free] = x
            out[:, a, self.columns] = full.reshape(c, k).T
        return out


def fit_semantics(
    takes: Sequence[CalibrationTake],
    *,
    base: FapSemantics | None = None,
    params: CalibrationParams | None = None,
    name: str = "calibrated",
    provenance: dict[str, object] | None = None,
    progress: Progress | None = None,
) -> FapSemantics:
    """A calibrated semantics fitted on ``takes`` (module doc), ``complete_rows`` over the
    demo face's feature points, with its provenance (takes, base, parameters)."""
    if not takes:
        raise TrackingError("calibration needs at least one take")
    params = params or CalibrationParams()
    model = landmark_model()
    base = base or standard_semantics()
    prior = base_coefficients(base, model)
    fit = _Fit(takes, params, model)
    coef = prior.copy()
    for i in range(params.iterations):
        if progress is not None:
            progress(f"calibration: iteration {i + 1}/{params.iterations}")
        coef = fit.coefficients(coef, prior)
    record: dict[str, object] = {
        "fit": "facecast calibrate (docs/TRACKING.md §11)",
        "base": base.name,
        "params": asdict(params),
        "takes": [{"name": t.name, "frames": len(t.displacements)} for t in takes],
        **(provenance or {}),
    }
    return FapSemantics(name, model.feature_points, coef, complete_rows=True, provenance=record)
