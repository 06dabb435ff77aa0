"""The capture score: 1 for a perfect copy, 0 for a face that does not move."""

from __future__ import annotations

import numpy as np
import pytest

from server.bench.capture.scoring import fap_vertex_map, motion_captured, score


def _truth(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(30, 10, 3)) + np.arange(10)[None, :, None]


def test_a_perfect_copy_captures_everything_and_stillness_nothing() -> None:
    truth = _truth()
    scored = np.arange(10)
    assert motion_captured(truth, truth, scored)[0] == pytest.approx(1.0)
    still = np.broadcast_to(truth.mean(axis=0), truth.shape)
    assert motion_captured(still, truth, scored)[0] == pytest.approx(0.0)
    assert motion_captured(truth.mean(axis=0) + 0.5 * (truth - truth.mean(axis=0)), truth, scored)[
        0
    ] == pytest.approx(0.5)


def test_a_constant_offset_changes_nothing() -> None:
    """Both sides are centred on the take's mean: the neutral frame's choice cancels."""
    truth = _truth(1)
    shifted = truth + np.array([3.0, -2.0, 1.0])
    assert motion_captured(shifted, truth, np.arange(10))[0] == pytest.approx(1.0)


def test_feature_points_are_not_scored_and_regions_are() -> None:
    truth = _truth(2)
    predicted = truth.copy()
    predicted[:, 0] += np.random.default_rng(3).normal(size=(30, 3))  # wrong at vertex 0 only
    result = score(predicted, truth, np.array([0]), {"a": np.array([0, 1]), "b": np.array([5])})
    assert result["motion_captured"] == pytest.approx(1.0)
    assert result["regions"] == {"a": 1.0, "b": 1.0}


def test_the_fap_vertex_bound_is_exact_for_linear_motion() -> None:
    rng = np.random.default_rng(4)
    faps = rng.normal(size=(40, 68))
    mix = rng.normal(size=(68, 10 * 3))
    truth = (faps @ mix).reshape(40, 10, 3) + 5.0
    np.testing.assert_allclose(fap_vertex_map(faps, truth), truth, atol=1e-8)
