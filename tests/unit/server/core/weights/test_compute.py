"""docs/ALGORITHM.md §6 invariants of ``compute_weights`` on the generated slit grid, in all three
modes and with the §9 options, and its input checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.core.geodesic import distances_from, edge_graph
from server.core.weights.compute import compute_weights
from server.core.weights.params import Metric, Mode, WeightParams
from server.core.weights.tables import Weights
from server.errors import WeightsError
from tests.support.meshes import SlitGrid, slit_grid

MODES = [Mode.FAITHFUL, Mode.ROBUST, Mode.CONTINUOUS]


@pytest.fixture(scope="module")
def grid() -> SlitGrid:
    return slit_grid(bump=2.0)


@pytest.fixture(scope="module", params=MODES, ids=[m.value for m in MODES])
def weights(request: pytest.FixtureRequest, grid: SlitGrid) -> Weights:
    return compute_weights(
        grid.vertices, grid.triangles, grid.fps, params=WeightParams(request.param)
    )


def _random_d(k: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(k, 3))


def test_interpolates_at_every_fp(weights: Weights, grid: SlitGrid) -> None:
    d = _random_d(len(grid.fps), 1)
    out = weights.apply(d)
    np.testing.assert_allclose(out[grid.fps], d, atol=1e-12)


def test_zero_displacement_moves_nothing(weights: Weights, grid: SlitGrid) -> None:
    out = weights.apply(np.zeros((len(grid.fps), 3)))
    assert not np.any(out)


def test_linear_in_d(weights: Weights, grid: SlitGrid) -> None:
    k = len(grid.fps)
    d1, d2 = _random_d(k, 2), _random_d(k, 3)
    lhs = weights.apply(2.5 * d1 - 0.75 * d2)
    rhs = 2.5 * weights.apply(d1) - 0.75 * weights.apply(d2)
    np.testing.assert_allclose(lhs, rhs, atol=1e-12)


def test_weights_and_coefficients_in_unit_interval(weights: Weights) -> None:
    for t in weights.tables:
        assert np.all(t.weight > 0.0)
        assert np.all(t.weight <= 1.0)
        assert np.all(t.coef >= 0.0)
        assert np.all(t.coef <= 1.0 + 1e-12)
        sums = np.bincount(np.repeat(np.arange(weights.vertex_count), t.row_lengths()), t.coef)
        assert np.all(sums <= 1.0 + 1e-12)


def test_equal_d_moves_every_covered_vertex_by_d(weights: Weights, grid: SlitGrid) -> None:
    shift = np.array([0.3, -1.2, 0.7])
    out = weights.apply(np.tile(shift, (len(grid.fps), 1)))
    t = weights.tables[0]
    covered = t.row_lengths() > 0
    if weights.params.mode is not Mode.FAITHFUL:
        covered &= t.coverage() >= 1.0  # fix 2 fades only where coverage < 1
    assert covered.sum() > 0.5 * weights.vertex_count
    np.testing.assert_allclose(out[covered], np.tile(shift, (covered.sum(), 1)), atol=1e-12)
    # Uncovered vertices (fix 3) stay put, partially covered ones move less, never more.
    norms = np.linalg.norm(out, axis=1)
    assert np.all(norms <= np.linalg.norm(shift) + 1e-12)
    assert not np.any(out[t.row_lengths() == 0])


def test_mirror_symmetric_weights(weights: Weights, grid: SlitGrid) -> None:
    for k in range(len(grid.fps)):
        w = weights.fp_weight(k)
        w_mirror = weights.fp_weight(int(grid.fp_mirror[k]))
        np.testing.assert_allclose(w, w_mirror[grid.mirror], atol=1e-12)


def test_slit_separates_the_lips(weights: Weights, grid: SlitGrid) -> None:
    d = np.zeros((len(grid.fps), 3))
    d[grid.lip_fp_lower, 1] = -1.0  # drop the lower lip's middle
    out = weights.apply(d)
    lower_motion = float(
        np.linalg.norm(out[grid.vertices.shape[0] - grid.lower.size :], axis=1).max()
    )
    assert lower_motion == pytest.approx(1.0)
    middle = np.abs(grid.vertices[grid.upper, 0]) <= (grid.upper.size // 2) / 2
    upper_motion = np.linalg.norm(out[grid.upper[middle]], axis=1)
    assert upper_motion.max() <= 0.05 * lower_motion
    # The lower lip's neighbours along the slit do follow.
    assert np.all(np.abs(out[grid.lower[middle], 1]) > 0.5)


def test_euclidean_raised_cosine_fails_the_slit(grid: SlitGrid) -> None:
    """The same motion with a Euclidean zone (Xface style) drags the upper lip along."""
    centre = grid.vertices[grid.fps[grid.lip_fp_lower]]
    dist = np.linalg.norm(grid.vertices - centre, axis=1)
    radius = 4.0  # one FP spacing: the smallest zone that reaches the next lower-lip FP
    w = np.where(dist < radius, 0.5 * (1.0 + np.cos(np.pi * dist / radius)), 0.0)
    middle = np.abs(grid.vertices[grid.upper, 0]) <= (grid.upper.size // 2) / 2
    assert w[grid.upper[middle]].max() > 0.05


def test_fp_rows_are_exact(weights: Weights, grid: SlitGrid) -> None:
    t = weights.tables[0]
    for k, v in enumerate(grid.fps):
        lo, hi = t.indptr[v], t.indptr[v + 1]
        assert t.columns[lo:hi].tolist() == [k]
        assert t.coef[lo:hi].tolist() == [1.0]


def test_robust_influence_is_bounded_by_d_cap(grid: SlitGrid) -> None:
    """Fix 4: no FP reaches farther than its farthest neighbour FP (faithful may)."""

    w = compute_weights(grid.vertices, grid.triangles, grid.fps)
    t = w.tables[0]
    unfolded = w.params.metric is Metric.UNFOLDED  # robust's default
    assert unfolded
    graph = edge_graph(grid.vertices, grid.triangles, unfolded=unfolded)
    dist = distances_from(graph, grid.fps)
    rows = np.repeat(np.arange(w.vertex_count), t.row_lengths())
    for k in range(len(grid.fps)):
        mine = t.columns == k
        reach = t.distance[mine].max()
        assert reach <= dist[k, grid.fps].max() + 1e-9
        assert np.allclose(t.distance[mine], dist[k, rows[mine]])


def test_per_axis_constraints(grid: SlitGrid) -> None:
    """An FP free along y is an ordinary vertex there: its y motion comes from the others."""
    masks = np.ones((len(grid.fps), 3), dtype=bool)
    free = grid.lip_fp_upper
    masks[free, 1] = False
    w = compute_weights(grid.vertices, grid.triangles, grid.fps, masks)
    assert len(w.tables) == 2
    assert w.axis_table.tolist() == [0, 1, 0]
    d = np.zeros((len(grid.fps), 3))
    d[grid.lip_fp_lower] = [0.0, -1.0, 0.0]
    d[:, 1] += 0.25  # everything rises a little, the free FP included (its own D is ignored)
    d[free, 1] = 100.0
    out = w.apply(d)
    v_free = grid.fps[free]
    assert 0.0 < out[v_free, 1] < 0.3  # interpolated from its neighbours, not 100
    np.testing.assert_allclose(out[grid.fps[masks[:, 1]], 1], d[masks[:, 1], 1], atol=1e-12)
    np.testing.assert_allclose(out[grid.fps, 0], d[:, 0], atol=1e-12)


def test_angle_limit_is_tunable(grid: SlitGrid) -> None:
    wide = compute_weights(grid.vertices, grid.triangles, grid.fps)
    narrow = compute_weights(
        grid.vertices, grid.triangles, grid.fps, params=WeightParams(Mode.FAITHFUL, math.pi / 6)
    )
    assert narrow.tables[0].columns.size < wide.tables[0].columns.size
    with pytest.raises(WeightsError, match="angle_limit"):
        WeightParams(Mode.ROBUST, 2.0)


@pytest.mark.parametrize(
    ("fps", "message"),
    [
        ([0, 5, 5], "share vertex 5"),
        ([0, 10**6], "outside the mesh"),
        ([-1, 3], "outside the mesh"),
    ],
)
def test_bad_feature_points(grid: SlitGrid, fps: list[int], message: str) -> None:
    with pytest.raises(WeightsError, match=message):
        compute_weights(grid.vertices, grid.triangles, np.asarray(fps))


def test_non_finite_vertex(grid: SlitGrid) -> None:
    v = grid.vertices.copy()
    v[7, 2] = np.nan
    with pytest.raises(WeightsError, match="vertex 7"):
        compute_weights(v, grid.triangles, grid.fps)


def test_bad_triangles(grid: SlitGrid) -> None:
    t = grid.triangles.copy()
    t[3, 1] = grid.vertices.shape[0]
    with pytest.raises(WeightsError, match="triangle 3"):
        compute_weights(grid.vertices, t, grid.fps)


def test_disconnected_component_is_not_reached(grid: SlitGrid) -> None:
    """A separate island (an eyeball, a loose part) gets no weights from skin FPs (fix 3)."""
    island = grid.vertices[:3] + np.array([100.0, 0.0, 0.0])
    v = np.concatenate([grid.vertices, island])
    n = grid.vertices.shape[0]
    t = np.concatenate([grid.triangles, [[n, n + 1, n + 2]]])
    w = compute_weights(v, t, grid.fps)
    assert w.tables[0].row_lengths()[n:].tolist() == [0, 0, 0]
    out = w.apply(np.ones((len(grid.fps), 3)))
    assert not np.any(out[n:])


@pytest.mark.parametrize("mode", [Mode.ROBUST, Mode.CONTINUOUS])
@pytest.mark.parametrize("metric", list(Metric))
def test_support_scale_keeps_the_invariants(mode: Mode, metric: Metric) -> None:
    g = slit_grid(bump=2.0)
    base = compute_weights(g.vertices, g.triangles, g.fps, params=WeightParams(mode, metric=metric))
    wide = compute_weights(
        g.vertices,
        g.triangles,
        g.fps,
        params=WeightParams(mode, metric=metric, support_scale=1.3),
    )
    d = np.random.default_rng(4).normal(size=(len(g.fps), 3))
    out = wide.apply(d)
    np.testing.assert_allclose(out[g.fps], d, atol=1e-12)  # interpolation (fix 1)
    same = wide.apply(np.ones((len(g.fps), 3)))
    covered = wide.tables[0].coverage() >= 1.0
    np.testing.assert_allclose(same[covered], 1.0, atol=1e-12)  # partition of unity
    # Supports overlap more: rows get longer, and the result differs from the paper's.
    assert wide.tables[0].row_lengths().sum() > base.tables[0].row_lengths().sum()
    assert not np.allclose(out, base.apply(d))
    # The slit still separates the lips' middles.
    lip = np.zeros((len(g.fps), 3))
    lip[g.lip_fp_lower, 1] = -1.0
    moved = wide.apply(lip)
    assert np.abs(moved[g.upper, 1]).max() < 0.25 * np.abs(moved[g.lower, 1]).max()


def test_mirror_symmetry_with_the_unfolded_metric() -> None:
    g = slit_grid(bump=2.0)
    w = compute_weights(g.vertices, g.triangles, g.fps, params=WeightParams(Mode.ROBUST))
    k = len(g.fps)
    m = w.tables[0].coef_matrix(k).toarray()  # type: ignore[attr-defined]
    np.testing.assert_allclose(m[g.mirror][:, g.fp_mirror], m, atol=1e-12)
    assert math.isclose(float(m.sum()), float(m[g.mirror].sum()))
