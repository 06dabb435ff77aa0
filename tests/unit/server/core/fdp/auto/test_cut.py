"""A fused mouth cut open along its lip line: the lips share only the corners afterwards."""

from __future__ import annotations

import numpy as np

from server.core.fdp.auto.cut import cut_open
from server.core.mesh import Mesh


def _fused_lips(columns: int = 6) -> Mesh:
    """Three rows of vertices (lower lip, the lip line, upper lip) on a plane, y up."""
    xs = np.arange(columns, dtype=np.float64)
    rows = [np.stack([xs, np.full(columns, y), np.zeros(columns)], axis=1) for y in (-1, 0, 1)]
    vertices = np.concatenate(rows)
    faces = []
    for r in range(2):
        for c in range(columns - 1):
            a, b = r * columns + c, r * columns + c + 1
            faces += [[a, b, b + columns], [a, b + columns, a + columns]]
    return Mesh(vertices, np.asarray(faces), uvs=np.zeros((len(vertices), 2), np.float32))


def test_the_lips_are_cut_apart_between_the_corners() -> None:
    mesh = _fused_lips()
    line = np.arange(6, 12)  # the middle row, corner to corner
    done = cut_open(mesh, line, np.array([0.0, 1.0, 0.0]))
    assert done is not None
    cut, copies = done
    assert sorted(copies) == list(range(7, 11))  # the corners 6 and 11 stay joined
    assert cut.vertex_count == mesh.vertex_count + 4
    np.testing.assert_array_equal(cut.vertices[copies[8]], mesh.vertices[8])
    assert cut.uvs is not None
    assert len(cut.uvs) == cut.vertex_count
    below = cut.vertices[cut.faces].mean(axis=1)[:, 1] < 0
    # the lower lip's faces use the copies, the upper lip's the originals
    assert not np.isin(cut.faces[below], list(copies)).any()
    assert not np.isin(cut.faces[~below], list(copies.values())).any()
    # a slit now runs along the line: its edges are boundary edges
    boundary = {tuple(e) for e in cut.boundary_edges().tolist()}
    assert (7, 8) in boundary
    assert (min(copies[7], copies[8]), max(copies[7], copies[8])) in boundary


def test_a_line_along_the_border_is_not_cut() -> None:
    mesh = _fused_lips()
    # the bottom row has faces on one side only
    assert cut_open(mesh, np.arange(0, 6), np.array([0.0, 1.0, 0.0])) is None
