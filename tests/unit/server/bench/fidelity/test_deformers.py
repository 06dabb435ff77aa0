"""The deformers bench fidelity scores beside the paper's: the fitted bounds and what a FAP
stream can carry."""

from __future__ import annotations

import numpy as np

from server.bench.fidelity.deformers import (
    fap_expressible,
    fap_filtered,
    fitted_linear_bound,
    fitted_local_convex,
)


def test_fitted_linear_bound_reproduces_a_linear_map() -> None:
    rng = np.random.default_rng(2)
    k, v = 4, 9
    true_map = rng.normal(size=(k * 3, v * 3))
    fp = rng.normal(size=(40, k, 3))
    allv = (fp.reshape(40, -1) @ true_map).reshape(40, v, 3)
    deform = fitted_linear_bound(fp, allv)
    probe = rng.normal(size=(k, 3))
    np.testing.assert_allclose(deform(probe), (probe.reshape(1, -1) @ true_map).reshape(v, 3))


def test_fitted_local_convex_recovers_convex_weights() -> None:
    rng = np.random.default_rng(3)
    fp_vertices = np.array([0, 1, 2])
    weights = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.2, 0.8, 0.0], [0.5, 0.25, 0.25]])
    support = weights > 0
    support[3, 2] = True  # allowed but unused: the fit must find ~0 there
    fp = rng.normal(size=(30, 3, 3))
    allv = np.einsum("vk,tka->tva", weights, fp)
    deform = fitted_local_convex(fp, allv, support, fp_vertices)
    probe = rng.normal(size=(3, 3))
    np.testing.assert_allclose(deform(probe), weights @ probe, atol=1e-3)


def test_fap_expressible_inputs() -> None:
    from protocol.feature_points import fp

    points = (fp("2.1"), fp("2.11"), fp("8.3"), fp("11.1"))
    axes, sign = fap_expressible(points)
    # 2.1: shift_jaw x, open_jaw y (down only), thrust_jaw z (forward only).
    assert axes[0].tolist() == [True, True, True]
    assert sign[0].tolist() == [0.0, -1.0, 1.0]
    assert not axes[1].any()  # chin corner: no FAP moves it, an anchor
    assert axes[2].tolist() == [True, True, False]  # outer lip corner: stretch and raise
    assert not axes[3].any()
    seen: list[np.ndarray] = []

    def spy(d: np.ndarray) -> np.ndarray:
        seen.append(d)
        return d

    d = np.array([[0.1, 0.5, -0.2], [1.0, 1.0, 1.0], [0.3, -0.4, 0.9], [1.0, 1.0, 1.0]])
    fap_filtered(spy, axes, sign)(d)
    # open_jaw cannot raise the jaw, thrust_jaw cannot pull it back: those parts are lost.
    expected = np.zeros((4, 3))
    expected[0, 0] = 0.1
    expected[2, :2] = [0.3, -0.4]
    np.testing.assert_allclose(seen[0], expected)
