"""The surface metrics and the support scale of the weights (WeightParams.metric/support_scale)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.core.geodesic import distances_from, edge_graph, unfolded_shortcuts
from server.core.weights import Metric, Mode, WeightParams, compute_weights
from server.errors import WeightsError
from tests.support.meshes import slit_grid


def _flat_grid(n: int = 11) -> tuple[np.ndarray, np.ndarray]:
    """A flat n x n unit grid, each square split along the same diagonal (zigzag-prone)."""
    xs, ys = np.meshgrid(np.arange(n, dtype=np.float64), np.arange(n, dtype=np.float64))
    verts = np.stack([xs.ravel(), ys.ravel(), np.zeros(n * n)], axis=1)
    tris = []
    for j in range(n - 1):
        for i in range(n - 1):
            a, b, c, d = j * n + i, j * n + i + 1, (j + 1) * n + i, (j + 1) * n + i + 1
            tris += [(a, b, d), (a, d, c)]
    return verts, np.array(tris, dtype=np.int64)


def test_shortcuts_are_straight_unfolded_paths() -> None:
    verts, tris = _flat_grid(3)
    pairs, lengths = unfolded_shortcuts(verts, tris)
    # Each interior edge of a flat grid gives the straight segment between the opposite
    # corners when it crosses the edge: here the knight's-move pairs, length sqrt(5).
    assert len(pairs) > 0
    np.testing.assert_allclose(
        lengths, np.linalg.norm(verts[pairs[:, 0]] - verts[pairs[:, 1]], axis=1)
    )
    assert np.all(pairs[:, 0] < pairs[:, 1])
    assert len({tuple(p) for p in pairs.tolist()}) == len(pairs)  # no duplicates
    mesh_edges = {tuple(e) for e in edge_graph(verts, tris).edges.tolist()}
    assert not mesh_edges & {tuple(p) for p in pairs.tolist()}


def test_unfolded_distances_are_closer_to_geodesic_and_never_shorter() -> None:
    verts, tris = _flat_grid()
    src = np.array([0])
    euclid = np.linalg.norm(verts - verts[0], axis=1)
    edges = distances_from(edge_graph(verts, tris), src)[0]
    unfolded = distances_from(edge_graph(verts, tris, unfolded=True), src)[0]
    # A flat surface: the geodesic is the Euclidean distance; both graphs are real paths.
    assert np.all(unfolded >= euclid - 1e-9)
    assert np.all(unfolded <= edges + 1e-12)
    far = euclid > 3
    rel_edges = (edges[far] / euclid[far] - 1).max()
    rel_unfolded = (unfolded[far] / euclid[far] - 1).max()
    assert rel_unfolded < 0.6 * rel_edges


def test_unfolded_metric_still_goes_round_the_slit() -> None:
    g = slit_grid(bump=2.0)
    graph = edge_graph(g.vertices, g.triangles, unfolded=True)
    up, low = g.fps[g.lip_fp_upper], g.fps[g.lip_fp_lower]
    d = distances_from(graph, np.array([up]))[0]
    # The lips' middles coincide in space; any surface path must go round a slit end.
    assert d[low] > 4.0
    assert not ({up, low} <= set(graph.edges[np.any(graph.edges == up, axis=1)].ravel()))


def test_mode_defaults_and_validation() -> None:
    assert WeightParams(Mode.FAITHFUL).metric is Metric.EDGES  # the §5 reference
    assert WeightParams(Mode.ROBUST).metric is Metric.UNFOLDED
    assert WeightParams(Mode.CONTINUOUS).metric is Metric.UNFOLDED
    assert WeightParams(Mode.ROBUST, metric="edges").metric is Metric.EDGES  # type: ignore[arg-type]
    with pytest.raises(WeightsError, match="unknown metric 'fmm'"):
        WeightParams(metric="fmm")  # type: ignore[arg-type]
    with pytest.raises(WeightsError, match="support_scale"):
        WeightParams(support_scale=0.5)
    with pytest.raises(WeightsError, match="not the paper"):
        WeightParams(Mode.FAITHFUL, support_scale=1.2)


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
