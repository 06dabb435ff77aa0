"""The rasteriser: which triangle each pixel shows, its barycentrics and depth."""

from __future__ import annotations

import numpy as np

from server.core.render.raster import framing, rasterise
from server.core.render.shade import sample_texture


def _quad() -> tuple[np.ndarray, np.ndarray]:
    vertices = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=np.float64)
    return vertices, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)


def test_a_square_fills_the_framed_image_and_its_points_unproject_onto_it() -> None:
    vertices, faces = _quad()
    view = framing(vertices, np.eye(3), 64, margin=0.0)
    frags = rasterise(vertices, faces, view)
    assert frags.covered.all()
    assert set(np.unique(frags.triangle).tolist()) == {0, 1}
    ys, xs = np.mgrid[0:64, 0:64]
    pix = np.stack([xs.ravel() + 0.5, ys.ravel() + 0.5], axis=1)
    back = view.unproject(pix, frags.depth.ravel().astype(np.float64))
    tri = frags.triangle.ravel()
    bary = frags.bary.reshape(-1, 3).astype(np.float64)
    from_bary = np.einsum("nk,nkd->nd", bary, vertices[faces[tri]])
    assert np.abs(back - from_bary).max() < 1e-4


def test_the_front_most_triangle_wins() -> None:
    vertices, faces = _quad()
    behind = vertices - np.array([0.0, 0.0, 1.0])
    both = np.concatenate([behind, vertices])
    tris = np.concatenate([faces, faces + 4])
    view = framing(both, np.eye(3), 32, margin=0.0)
    frags = rasterise(both, tris, view)
    assert (frags.triangle >= 2).all()
    front = view.project(vertices)[0, 2]
    assert np.allclose(frags.depth, front, atol=1e-5)


def test_a_texture_is_sampled_at_the_corner_uvs_with_v_up() -> None:
    vertices, faces = _quad()
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float32)
    texture = np.zeros((2, 2, 3), dtype=np.uint8)
    texture[0] = 255  # the top row of the image is v = 1
    frags = rasterise(vertices, faces, framing(vertices, np.eye(3), 32, margin=0.0))
    colour = sample_texture(frags, uv[faces], texture)
    assert colour[2, 16, 0] > 0.9  # top of the screen
    assert colour[29, 16, 0] < 0.1
