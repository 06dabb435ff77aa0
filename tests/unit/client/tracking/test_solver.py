"""Bounded least squares for FAPs, and the causal smoothing."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from client.errors import TrackingError
from client.tracking.solver import RIDGE, FapSolver, fap_bounds, smooth
from protocol.faps import NUM_FAPS


def _problem(seed: int, m: int = 60, n: int = 8) -> tuple[np.ndarray, list[int]]:
    rng = np.random.default_rng(seed)
    basis = np.zeros((m, NUM_FAPS))
    faps = [3, 4, 5, 19, 31, 41, 53, 59][:n]
    basis[:, [f - 1 for f in faps]] = rng.normal(size=(m, n)) * 1e-3
    return basis, faps


def _reference(basis: np.ndarray, faps: list[int], y: np.ndarray) -> np.ndarray:
    """The same problem through scipy: ridge rows appended, bounds as given."""
    cols = [f - 1 for f in faps]
    b = basis[:, cols]
    ridge = np.diag(np.sqrt(RIDGE * np.einsum("mn,mn->n", b, b)))
    a = np.vstack([b, ridge])
    t = np.concatenate([y, np.zeros(len(cols))])
    bounds = fap_bounds()[cols]
    return np.asarray(lsq_linear(a, t, bounds=(bounds[:, 0], bounds[:, 1]), tol=1e-12).x)


@pytest.mark.parametrize("seed", range(5))
def test_the_solution_is_the_bounded_least_squares_optimum(seed: int) -> None:
    basis, faps = _problem(seed)
    rng = np.random.default_rng(100 + seed)
    truth = np.zeros(NUM_FAPS)
    truth[[f - 1 for f in faps]] = rng.normal(size=len(faps)) * 300
    y = basis @ truth + rng.normal(size=len(basis)) * 1e-4
    solver = FapSolver(basis)
    assert solver.faps == tuple(faps)
    got = solver.solve(y)
    np.testing.assert_allclose(got[[f - 1 for f in faps]], _reference(basis, faps, y), atol=1e-3)
    assert got[2] >= 0  # open_jaw is unidirectional
    assert got[40] >= 0  # lift_l_cheek too


def test_many_frames_at_once_equal_one_at_a_time() -> None:
    basis, _ = _problem(7)
    rng = np.random.default_rng(7)
    ys = rng.normal(size=(5, len(basis))) * 0.3
    solver = FapSolver(basis)
    together = solver.solve(ys)
    for y, row in zip(ys, together, strict=True):
        np.testing.assert_allclose(solver.solve(y), row, rtol=1e-10, atol=1e-10)


def test_values_stay_in_each_faps_range() -> None:
    basis, _faps = _problem(3)
    y = basis @ np.where(np.arange(NUM_FAPS) == 3, 1e6, 0.0)  # far beyond FAP 4's range
    got = FapSolver(basis).solve(y)
    bounds = fap_bounds()
    assert got[3] == pytest.approx(bounds[3, 1])
    assert np.all(got >= bounds[:, 0])
    assert np.all(got <= bounds[:, 1])


def test_columns_the_model_cannot_move_are_not_solved() -> None:
    basis, _faps = _problem(1)
    solver = FapSolver(basis, faps=[3, 4])
    assert solver.faps == (3, 4)
    got = solver.solve(np.ones(len(basis)))
    assert np.count_nonzero(got) <= 2


def test_a_frame_without_data_gives_nan() -> None:
    basis, _ = _problem(2)
    y = np.ones((2, len(basis)))
    y[1, 3] = np.nan
    got = FapSolver(basis).solve(y)
    assert np.all(np.isfinite(got[0]))
    assert np.all(np.isnan(got[1]))


def test_a_wrongly_shaped_model_or_target_is_refused() -> None:
    with pytest.raises(TrackingError, match="68"):
        FapSolver(np.zeros((3, 5)))
    basis, _ = _problem(0)
    with pytest.raises(TrackingError, match="coordinates"):
        FapSolver(basis).solve(np.zeros(len(basis) + 1))


def test_smoothing_follows_a_step_by_the_time_constant() -> None:
    times = np.arange(6) / 10.0
    values = np.zeros((6, NUM_FAPS))
    values[1:, 2] = 100.0
    out = smooth(values, times, 0.1)
    assert out[0, 2] == 0.0
    assert out[1, 2] == pytest.approx(100.0 * (1 - np.exp(-1.0)))
    assert out[5, 2] == pytest.approx(100.0 * (1 - np.exp(-5.0)))
    np.testing.assert_array_equal(smooth(values, times, 0.0), values)
    with pytest.raises(TrackingError, match="finite time"):
        smooth(values, times, -1.0)
