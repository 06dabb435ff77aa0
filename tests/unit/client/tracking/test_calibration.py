"""Fitting a semantics: it recovers a known one, stays standard without data, ignores outliers.

Synthetic takes with ground truth: FAP sequences played through a known semantics on the
demo face's landmarks (``W · (c ⊙ u) · f``), which the fit must find again.
"""

from __future__ import annotations

import numpy as np
import pytest

from client.errors import TrackingError
from client.tracking.calibration import (
    CalibrationParams,
    CalibrationTake,
    base_coefficients,
    fit_semantics,
)
from client.tracking.calibration_prior import mirrored, support
from client.tracking.landmark_model import landmark_model
from client.tracking.solver import FapSolver
from protocol.faps import NUM_FAPS, Fapu
from protocol.semantics import fap_units, standard_semantics

FAPU = {Fapu.MNS: 30.0, Fapu.MW: 75.0, Fapu.ES: 95.0, Fapu.ENS: 70.0, Fapu.IRISD: 13.0}
"""A performer's FAPU0 in pixels."""
MOVED = (3, 5, 12, 13, 19, 20, 31, 32, 52, 53, 54, 59, 60)


def _truth() -> np.ndarray:
    """A known semantics: the standard one plus mirror-symmetric changes inside the support."""
    model = landmark_model()
    base = base_coefficients(standard_semantics(), model)
    rng = np.random.default_rng(5)
    allowed = (
        support(model.feature_points)[:, None, :]
        & np.isin(np.arange(NUM_FAPS) + 1, MOVED)[None, None, :]
    )
    change = np.where(allowed, rng.normal(0.0, 0.15, base.shape), 0.0)
    change = 0.5 * (change + mirrored(change, model.feature_points))
    return np.asarray(base + change)


def _take(coef: np.ndarray, frames: int, seed: int, outliers: int = 0) -> CalibrationTake:
    model = landmark_model()
    rng = np.random.default_rng(seed)
    f = np.zeros((frames, NUM_FAPS))
    f[:, [n - 1 for n in MOVED]] = rng.uniform(-150, 150, (frames, len(MOVED)))
    f[:, 2] = np.abs(f[:, 2])  # open_jaw only opens
    units = fap_units({u: v / 1024.0 for u, v in FAPU.items()}) / FAPU[Fapu.ES]
    scaled = coef * np.nan_to_num(units)[None, None, :]
    y = np.einsum("vk,kan,tn->tva", model.weights, scaled, f)
    y += rng.normal(0.0, 1e-5, y.shape)
    y[:outliers] = rng.normal(0.0, 0.05, y[:outliers].shape)  # a hand over the mouth
    return CalibrationTake(f"synthetic-{seed}", y, units, np.ones(frames))


def _standard_coef() -> np.ndarray:
    return base_coefficients(standard_semantics(), landmark_model())


def _unexplained(coef: np.ndarray, take: CalibrationTake) -> float:
    """The fraction of a take's landmark motion the tracker cannot reproduce under ``coef``."""
    model = landmark_model()
    scaled = coef * np.nan_to_num(take.units)[None, None, :]
    basis = np.einsum("vk,kan->van", model.weights, scaled).reshape(-1, NUM_FAPS)
    y = take.displacements.reshape(len(take.displacements), -1)
    f = FapSolver(basis).solve(y)
    return float(np.linalg.norm(y - f @ basis.T) / np.linalg.norm(y))


def test_the_fit_explains_a_new_take_of_the_same_face() -> None:
    """The fit need not find the very coefficients (FAPs and coefficients trade a linear
    mixing), but under it the tracker must reproduce an unseen take as the truth does."""
    truth = _truth()
    takes = [_take(truth, 150, seed) for seed in (1, 2)]
    fitted = fit_semantics(takes, params=CalibrationParams(shrinkage=1e-4, iterations=4))
    unseen = _take(truth, 80, 7)
    standard = _unexplained(_standard_coef(), unseen)
    assert standard > 0.2  # the standard semantics misses much of it
    assert _unexplained(fitted.coefficients, unseen) < 0.1 * standard
    assert fitted.complete_rows
    assert fitted.provenance["takes"] == [
        {"name": "synthetic-1", "frames": 150},
        {"name": "synthetic-2", "frames": 150},
    ]


def test_with_little_data_the_fit_stays_standard() -> None:
    truth = _truth()
    fitted = fit_semantics([_take(truth, 3, 9)], params=CalibrationParams(shrinkage=10.0))
    change = np.abs(fitted.coefficients - _standard_coef()).max()
    assert change < 0.05 * np.abs(truth - _standard_coef()).max()


def test_outlying_frames_do_not_drive_the_fit() -> None:
    truth = _truth()
    params = CalibrationParams(shrinkage=1e-4)
    clean = fit_semantics([_take(truth, 200, 4)], params=params)
    dirty = [_take(truth, 200, 4, outliers=12)]
    robust = fit_semantics(dirty, params=params)
    naive = fit_semantics(dirty, params=CalibrationParams(shrinkage=1e-4, robust=0.0))
    unseen = _take(truth, 80, 8)
    missed = _unexplained(robust.coefficients, unseen)
    assert missed < 0.5 * _unexplained(naive.coefficients, unseen)
    assert missed < 2.0 * _unexplained(clean.coefficients, unseen)


def test_the_fit_is_mirror_symmetric_and_inside_the_support() -> None:
    fitted = fit_semantics([_take(_truth(), 60, 3)])
    points = landmark_model().feature_points
    coef = fitted.coefficients
    np.testing.assert_allclose(mirrored(coef, points), coef, atol=1e-9)
    change = np.abs(coef - _standard_coef()).max(axis=1) > 1e-12
    assert not (change & ~support(points)).any()


def test_no_take_is_an_error() -> None:
    with pytest.raises(TrackingError, match="at least one take"):
        fit_semantics([])
