"""The compiled ELL kernel against the scipy float64 reference, and the FAP -> FP matrix A."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.faps import NUM_FAPS, Fapu, Motion, fap, fap_index
from protocol.feature_points import FEATURE_POINTS, FeaturePoint
from server.core.operator import UNIDIRECTIONAL, DeformOperator, build_ell, fap_matrix
from server.core.weights.compute import compute_weights
from server.core.weights.params import Mode, WeightParams
from tests.support.meshes import slit_grid

FAPU = {Fapu.IRISD: 0.01, Fapu.ES: 0.02, Fapu.ENS: 0.03, Fapu.MNS: 0.04, Fapu.MW: 0.05}


def _operator(mode: Mode, masks: np.ndarray | None = None) -> DeformOperator:
    g = slit_grid(bump=1.5)
    w = compute_weights(g.vertices, g.triangles, g.fps, masks, WeightParams(mode))
    return DeformOperator(w, FEATURE_POINTS[: len(g.fps)], FAPU)


@pytest.mark.parametrize("mode", list(Mode))
def test_shared_kernel_matches_scipy(mode: Mode) -> None:
    op = _operator(mode)
    assert op.ell.shared
    disp = np.random.default_rng(4).normal(size=(op.fp_count, 3)).astype(np.float32)
    out = np.empty((op.vertex_count, 3), dtype=np.float32)
    op.apply_fp(disp, out)
    ref = op.weights.apply(disp.astype(np.float64))
    np.testing.assert_allclose(out, ref, atol=2e-6)


def test_per_axis_kernel_matches_scipy() -> None:
    g = slit_grid()
    masks = np.ones((len(g.fps), 3), dtype=bool)
    masks[::3, 0] = False
    masks[1::4, 2] = False
    op = _operator(Mode.ROBUST, masks)
    assert not op.ell.shared
    assert op.ell.weights.shape == (*op.ell.indices.shape, 3)
    disp = np.random.default_rng(5).normal(size=(op.fp_count, 3)).astype(np.float32)
    out = np.empty((op.vertex_count, 3), dtype=np.float32)
    op.apply_fp(disp, out)
    np.testing.assert_allclose(out, op.weights.apply(disp.astype(np.float64)), atol=2e-6)


def test_ell_padding_is_inert() -> None:
    op = _operator(Mode.CONTINUOUS)
    ell = build_ell(op.weights)
    lens = op.weights.tables[0].row_lengths()
    assert ell.width == lens.max()
    for v in np.flatnonzero(lens < ell.width)[:50]:
        assert not np.any(ell.weights[v, lens[v] :])


def test_fap_matrix_folds_fapu_and_direction() -> None:
    fps = [FeaturePoint.parse(s) for s in ("2.1", "2.3", "4.1", "8.3")]
    a = fap_matrix(fps, FAPU)
    assert a.shape == (12, NUM_FAPS)
    # open_jaw moves 2.1 down by MNS; shift_jaw moves it right (-x) by MW.
    assert a[1, fap_index(3)] == pytest.approx(-FAPU[Fapu.MNS])
    assert a[0, fap_index(15)] == pytest.approx(-FAPU[Fapu.MW])
    assert a[2, fap_index(14)] == pytest.approx(FAPU[Fapu.MNS])  # thrust_jaw: +z
    assert a[4, fap_index(5)] == pytest.approx(FAPU[Fapu.MNS])  # raise_b_midlip: up
    assert a[6, fap_index(37)] == pytest.approx(-FAPU[Fapu.ES])  # squeeze_l_eyebrow: right
    assert a[9, fap_index(53)] == pytest.approx(FAPU[Fapu.MW])  # stretch_l_cornerlip_o: left
    # 4 FPs, the FAPs that move them and nothing else.
    moved = {int(n) + 1 for n in np.flatnonzero(np.any(a != 0, axis=0))}
    expected = {
        f.number
        for f in map(fap, range(3, 69))
        if f.feature_point in fps and f.motion is Motion.TRANSLATION
    }
    assert moved == expected


def test_unidirectional_faps_clamp_at_zero() -> None:
    op = _operator(Mode.ROBUST)
    assert UNIDIRECTIONAL[fap_index(3)]
    assert not UNIDIRECTIONAL[fap_index(5)]
    vals = np.zeros(NUM_FAPS, dtype=np.float32)
    vals[fap_index(3)] = -500.0  # open_jaw cannot close past neutral
    assert not np.any(op.fp_displacements(vals))
    vals[fap_index(3)] = 500.0
    assert np.any(op.fp_displacements(vals))


def test_apply_matches_reference_for_fap_vectors() -> None:
    op = _operator(Mode.ROBUST)
    vals = np.random.default_rng(6).normal(scale=300, size=NUM_FAPS).astype(np.float32)
    vals[:2] = 0
    out = np.empty((op.vertex_count, 3), dtype=np.float32)
    op.apply(vals, out)
    np.testing.assert_allclose(out, op.apply_reference(vals), atol=1e-4)


@pytest.mark.parametrize("per_axis", [False, True])
def test_fused_rotation_matches_two_passes(per_axis: bool) -> None:
    from protocol.rotations import axis_rotation
    from server.core.operator import rotate_displacements

    g = slit_grid(bump=1.0)
    masks = np.ones((len(g.fps), 3), dtype=bool)
    if per_axis:
        masks[::2, 1] = False
    op = _operator(Mode.ROBUST, masks)
    assert op.ell.shared is not per_axis
    neutral = g.vertices.astype(np.float32)
    disp = np.random.default_rng(8).normal(size=(op.fp_count, 3)).astype(np.float32)
    rot = axis_rotation(1, 0.3) @ axis_rotation(0, -0.1)
    pivot = np.array([0.5, 2.0, -4.0])
    fused = np.empty((op.vertex_count, 3), dtype=np.float32)
    op.apply_fp_rotated(disp, fused, neutral, rot, pivot)
    two = np.empty_like(fused)
    op.apply_fp(disp, two)
    rotate_displacements(neutral, two, rot, pivot)
    np.testing.assert_allclose(fused, two, atol=1e-5)
    expected = (neutral + op.weights.apply(disp) - pivot) @ rot.T + pivot - neutral
    np.testing.assert_allclose(fused, expected, atol=1e-4)
