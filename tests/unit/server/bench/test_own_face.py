"""``bench own-face``'s head: a textured mesh split 1 → 4 keeps its vertices, seams and texture;
and the server's stage lines it reports."""

from __future__ import annotations

import numpy as np

from server.bench.own_face.bench import _stage_seconds
from server.bench.own_face.head import split_once, subdivided_head
from server.core.mesh import Mesh
from server.core.texture import Texture


def _quad() -> Mesh:
    corners = np.array([[[0, 0], [1, 0], [1, 1]], [[0.5, 0.5], [1, 1], [0, 1]]], dtype=np.float32)
    return Mesh(
        np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float64),
        np.array([[0, 1, 2], [0, 2, 3]]),
        corner_uvs=corners,
        texture=Texture(b"png", "image/png", 1, 1),
    )


def test_a_split_keeps_the_vertices_and_splits_the_uvs_per_corner() -> None:
    quad = _quad()
    split = split_once(quad)
    assert split.vertex_count == 4 + 5  # one new vertex per edge
    assert split.face_count == 8
    np.testing.assert_array_equal(split.vertices[:4], quad.vertices)
    assert split.texture is quad.texture
    assert split.corner_uvs is not None
    # the first child of triangle 0 keeps its corner a and the midpoints of ab and ca
    np.testing.assert_allclose(split.corner_uvs[0], np.array([[0, 0], [0.5, 0], [0.5, 0.5]]))
    # the seam survives: vertex 0 has UV (0.5, 0.5) in the children of triangle 1
    assert (split.corner_uvs[split.faces == 0] == [0.5, 0.5]).all(axis=1).any()
    assert subdivided_head(quad, 30).vertex_count >= 27


def test_the_servers_stage_lines_are_read() -> None:
    log = [
        "INFO server.loading.fdp_jobs: face tagged load_s=1.50 views_s=8.25 total_s=12.00",
        "INFO server.loading.face_jobs: face built id=head parse_s=0.11 weights_s=0.70 "
        "cached=False parent_s=0.020",
    ]
    assert _stage_seconds(log) == [
        {"tagged": {"load_s": 1.5, "views_s": 8.25, "total_s": 12.0}},
        {"face": "head", "parse_s": 0.11, "weights_s": 0.7, "cached": False},
    ]
