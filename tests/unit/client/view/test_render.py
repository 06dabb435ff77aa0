"""The software rasteriser: triangles filled, the nearest one shown, the same pixels every time."""

from __future__ import annotations

import numpy as np
import pytest

from client.errors import ClientError
from client.view.render import SoftwareRenderer, check_image_size
from tests.support.cornered import with_far_corners

BACKGROUND = (24, 26, 32)
"""The renderer's default background."""


def _two_triangles() -> tuple[np.ndarray, np.ndarray]:
    """A big far triangle and a small near one in front of its centre."""
    vertices = np.array(
        [
            [-1.0, -1.0, 0.0],
            [1.0, -1.0, 0.0],
            [0.0, 1.0, 0.0],
            [-0.2, -0.2, 0.5],
            [0.2, -0.2, 0.5],
            [0.0, 0.2, 0.5],
        ],
        dtype=np.float32,
    )
    return vertices, np.array([[0, 1, 2], [3, 4, 5]], dtype=np.int64)


def test_rasteriser_fills_triangles_and_keeps_the_background() -> None:
    vertices, triangles = _two_triangles()
    image = SoftwareRenderer(triangles[:1], vertices, 64, 64).render(vertices)
    assert image.shape == (64, 64, 3)
    assert image.dtype == np.uint8
    assert tuple(image[32, 32]) != BACKGROUND  # inside the triangle
    assert tuple(image[2, 2]) == BACKGROUND  # outside, top-left corner
    covered = np.any(image != BACKGROUND, axis=2).mean()
    assert 0.3 < covered < 0.6  # half the framed square, minus the margin


@pytest.mark.parametrize("order", [[0, 1], [1, 0]])
def test_z_buffer_shows_the_nearest_triangle_whatever_the_order(order: list[int]) -> None:
    vertices, triangles = _two_triangles()
    # Tilt the near triangle so its shade differs from the far one's.
    vertices[3:, 2] += np.array([0.0, 0.3, 0.0], dtype=np.float32)
    renderer = SoftwareRenderer(triangles[order], vertices, 64, 64)
    image = renderer.render(vertices)
    far_only = SoftwareRenderer(triangles[:1], vertices, 64, 64).render(vertices)
    near_only = SoftwareRenderer(triangles[1:], vertices, 64, 64).render(vertices)
    centre = (33, 32)
    assert tuple(image[centre]) == tuple(near_only[centre])
    assert tuple(image[centre]) != tuple(far_only[centre])


def test_rasteriser_is_deterministic_and_checks_shapes() -> None:
    vertices, triangles = _two_triangles()
    renderer = SoftwareRenderer(triangles, vertices, 48, 48)
    assert np.array_equal(renderer.render(vertices), renderer.render(vertices.copy()))
    with pytest.raises(ValueError, match="vertices must be"):
        renderer.render(vertices[:3])
    with pytest.raises(ValueError, match="triangle indices"):
        SoftwareRenderer(np.array([[0, 1, 9]]), vertices, 48, 48)


@pytest.mark.parametrize("size", [15, 4097])
def test_an_image_size_the_renderer_cannot_take_is_refused_up_front(size: int) -> None:
    with pytest.raises(ClientError, match=r"--size must be 16\.\.4096"):
        check_image_size(size)


def test_a_textured_quad_samples_its_image_per_corner_across_a_seam() -> None:
    # Two triangles of one quad share the diagonal; their corner UVs point into two halves
    # of a two-colour image, so the shared vertices carry two UVs each (a seam).
    vertices = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=np.float32)
    triangles = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)
    image = np.zeros((8, 8, 3), dtype=np.uint8)
    image[:, :4] = (220, 30, 30)
    image[:, 4:] = (30, 30, 220)
    corner_uvs = np.array(
        [[[0.6, 0.1], [0.9, 0.1], [0.9, 0.9]], [[0.1, 0.1], [0.4, 0.9], [0.1, 0.9]]],
        dtype=np.float32,
    )
    out = SoftwareRenderer(
        triangles, vertices, 64, 64, corner_uvs=corner_uvs, texture=image
    ).render(vertices)
    lower_right, upper_left = out[48, 48].astype(int), out[16, 16].astype(int)
    assert lower_right[2] > lower_right[0] + 100  # triangle 0: blue
    assert upper_left[0] > upper_left[2] + 100  # triangle 1: red
    plain = SoftwareRenderer(triangles, vertices, 64, 64).render(vertices)
    assert tuple(plain[48, 48]) == tuple(plain[16, 16])  # no texture: one skin tone
    with pytest.raises(ValueError, match="corner_uvs"):
        SoftwareRenderer(triangles, vertices, 64, 64, corner_uvs=corner_uvs[:1], texture=image)


def test_far_unused_vertices_do_not_shrink_the_framed_face() -> None:
    vertices, triangles = _two_triangles()
    cornered = with_far_corners(vertices)
    alone = SoftwareRenderer(triangles, vertices, 64, 64).render(vertices)
    framed = SoftwareRenderer(triangles, cornered, 64, 64).render(cornered)
    assert np.array_equal(framed, alone), "the corners no triangle uses change nothing"
    # what framing every vertex did: two opposite corners in zero-area triangles (drawn as
    # nothing) make the whole box framed, and the face shrinks to the middle of the image
    pinned = np.vstack([triangles, [[6, 6, 6], [13, 13, 13]]])
    every = SoftwareRenderer(pinned, cornered, 64, 64)
    covered = np.any(every.render(cornered) != BACKGROUND, axis=2)
    assert covered.mean() < np.any(alone != BACKGROUND, axis=2).mean() / 2
