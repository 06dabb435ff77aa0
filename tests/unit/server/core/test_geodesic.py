"""Surface distances: the unfolded metric's shortcuts are real surface paths that never cross a
hole (docs/ALGORITHM.md §9.1)."""

from __future__ import annotations

import numpy as np

from server.core.geodesic import distances_from, edge_graph, unfolded_shortcuts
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
