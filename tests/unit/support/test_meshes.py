"""The generated slit grid of ``tests/support/meshes.py`` is what the weights tests assume (so a
broken fixture cannot make them pass vacuously)."""

from __future__ import annotations

import numpy as np

from server.core.geodesic import edge_graph, unique_edges
from tests.support.meshes import slit_grid


def test_slit_lips_share_no_edge() -> None:
    g = slit_grid()
    edges = unique_edges(g.triangles)
    upper, lower = set(g.upper.tolist()), set(g.lower.tolist())
    crossing = [e for e in edges.tolist() if (e[0] in upper and e[1] in lower) or
                (e[1] in upper and e[0] in lower)]  # fmt: skip
    assert crossing == []
    assert np.array_equal(g.vertices[g.upper], g.vertices[g.lower])


def test_mirror_maps_edges_to_edges() -> None:
    g = slit_grid(bump=2.0)
    edges = {tuple(e) for e in unique_edges(g.triangles).tolist()}
    mirrored = {tuple(sorted((int(g.mirror[a]), int(g.mirror[b])))) for a, b in edges}
    assert mirrored == edges
    flipped = g.vertices[g.mirror] * np.array([-1.0, 1.0, 1.0])
    assert np.allclose(flipped, g.vertices)
    assert np.array_equal(g.fps[g.fp_mirror], g.mirror[g.fps])


def test_grid_is_connected_around_the_slit() -> None:
    from scipy.sparse.csgraph import connected_components

    g = slit_grid()
    n, _ = connected_components(edge_graph(g.vertices, g.triangles).matrix, directed=False)
    assert n == 1
