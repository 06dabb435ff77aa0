"""Hypothesis: docs/ALGORITHM.md §6 invariants hold on any slit grid, any FP set, in every mode."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from server.core.weights.compute import compute_weights
from server.core.weights.params import Mode, WeightParams
from tests.support.meshes import SlitGrid, slit_grid

SETTINGS = settings(max_examples=40, deadline=None)

grids = st.builds(
    slit_grid,
    half=st.integers(3, 7),
    rows=st.sampled_from([7, 9, 11, 13]),
    slit=st.integers(1, 3),
    step=st.integers(2, 3),
    bump=st.floats(0.0, 3.0),
)
modes = st.sampled_from(list(Mode))
limits = st.sampled_from([math.pi / 2, math.pi / 3, 1.2])


@st.composite
def fp_sets(draw: st.DrawFn, grid: SlitGrid) -> np.ndarray:
    """A random set of distinct FP vertices (at least 2) on the grid."""
    n = grid.vertices.shape[0]
    k = draw(st.integers(2, min(30, n)))
    return np.asarray(draw(st.lists(st.integers(0, n - 1), min_size=k, max_size=k, unique=True)))


@st.composite
def cases(draw: st.DrawFn) -> tuple[SlitGrid, np.ndarray, WeightParams, np.ndarray]:
    grid = draw(grids)
    fps = grid.fps if draw(st.booleans()) else draw(fp_sets(grid))
    params = WeightParams(draw(modes), draw(limits))
    seed = draw(st.integers(0, 2**31))
    d = np.random.default_rng(seed).normal(size=(len(fps), 3))
    return grid, fps, params, d


@SETTINGS
@given(cases())
def test_interpolation_zero_and_linearity(
    case: tuple[SlitGrid, np.ndarray, WeightParams, np.ndarray],
) -> None:
    grid, fps, params, d = case
    w = compute_weights(grid.vertices, grid.triangles, fps, params=params)
    out = w.apply(d)
    np.testing.assert_allclose(out[fps], d, atol=1e-12)
    assert not np.any(w.apply(np.zeros_like(d)))
    d2 = np.roll(d, 1, axis=0) * 0.5
    np.testing.assert_allclose(w.apply(d - 3.0 * d2), out - 3.0 * w.apply(d2), atol=1e-10)


@SETTINGS
@given(cases())
def test_weights_bounded_and_partition_of_unity(
    case: tuple[SlitGrid, np.ndarray, WeightParams, np.ndarray],
) -> None:
    grid, fps, params, _ = case
    w = compute_weights(grid.vertices, grid.triangles, fps, params=params)
    t = w.tables[0]
    assert np.all((t.weight > 0) & (t.weight <= 1))
    assert np.all((t.coef >= 0) & (t.coef <= 1 + 1e-12))
    assert np.all(t.distance >= 0)
    rows = np.repeat(np.arange(w.vertex_count), t.row_lengths())
    sums = np.bincount(rows, t.coef, minlength=w.vertex_count)
    covered = t.row_lengths() > 0
    if params.mode is Mode.FAITHFUL:
        np.testing.assert_allclose(sums[covered], 1.0, atol=1e-12)
    else:
        # fix 2: eq. (5) faded by min(1, coverage), so the rim of the FP cloud eases to 0
        np.testing.assert_allclose(sums, np.minimum(1.0, t.coverage()), atol=1e-12)
    shift = np.array([1.0, -2.0, 0.5])
    moved = w.apply(np.tile(shift, (len(fps), 1)))
    np.testing.assert_allclose(moved, sums[:, None] * shift, atol=1e-10)


@SETTINGS
@given(grids, modes)
def test_symmetric_grid_gives_symmetric_weights(grid: SlitGrid, mode: Mode) -> None:
    w = compute_weights(grid.vertices, grid.triangles, grid.fps, params=WeightParams(mode))
    for k in range(len(grid.fps)):
        np.testing.assert_allclose(
            w.fp_weight(k), w.fp_weight(int(grid.fp_mirror[k]))[grid.mirror], atol=1e-12
        )


@SETTINGS
@given(grids, modes)
def test_slit_lips_do_not_drag_each_other(grid: SlitGrid, mode: Mode) -> None:
    """Only the lower lip's middle FP moves (corners and upper middle are anchors): upper-lip
    vertices at least two edges from the slit's ends move less than 5 %, because the surface
    path round the end of the slit is long. (Without corner FPs, a slit barely longer than the
    FP spacing leaks up to ~10 % round its ends in faithful mode: found by this test.)"""
    w = compute_weights(grid.vertices, grid.triangles, grid.fps, params=WeightParams(mode))
    d = np.zeros((len(grid.fps), 3))
    d[grid.lip_fp_lower, 1] = -1.0
    out = w.apply(d)
    slit = (grid.upper.size + 1) // 2  # slit columns are |i| < slit
    inner = np.abs(grid.vertices[grid.upper, 0]) <= slit - 2
    assert np.all(np.linalg.norm(out[grid.upper[inner]], axis=1) <= 0.05)
