"""Mirror symmetry on the demo face: a left FAP moves the mirror image of what the right one moves.

The MediaPipe canonical mesh is mirror-symmetric: every vertex's image under x -> -x is
another vertex at distance 0.0 (measured below, not assumed), the edge set maps onto itself and
the demo FDP pairs left and right points on mirror vertices. So the tolerance is float32 noise
plus the measured asymmetry (times the motion's size, which is what an asymmetry can perturb).
"""

from __future__ import annotations

import numpy as np
import pytest

from server.core.face import Face
from server.core.weights.params import Mode
from server.errors import MeshError

MIRROR_PAIRS = [(31, 32), (33, 34), (35, 36), (37, 38), (19, 20), (21, 22), (53, 54), (59, 60),
                (55, 56), (57, 58), (6, 7), (12, 13), (39, 40), (41, 42), (61, 62)]  # fmt: skip


def _face(mode: Mode) -> Face:
    try:
        return Face.demo(mode)
    except MeshError as exc:
        pytest.skip(str(exc))


def _mirror_map(face: Face) -> tuple[np.ndarray, float]:
    from scipy.spatial import cKDTree

    x = face.mesh.vertices
    dist, image = cKDTree(x).query(x * np.array([-1.0, 1.0, 1.0]))
    return np.asarray(image, dtype=np.int64), float(dist.max())


@pytest.mark.parametrize("mode", list(Mode), ids=[m.value for m in Mode])
def test_left_and_right_faps_are_mirror_images(mode: Mode) -> None:
    face = _face(mode)
    image, asymmetry = _mirror_map(face)
    assert asymmetry <= 1e-9 * face.bbox_diagonal  # the measured asymmetry: 0.0 on this mesh
    flip = np.array([-1.0, 1.0, 1.0], dtype=np.float32)
    for left, right in MIRROR_PAIRS:
        d_left = face.deform({left: 300.0})
        d_right = face.deform({right: 300.0})
        size = float(np.abs(d_left).max())
        assert size > 0, f"FAP {left} moves nothing"
        moved_left = set(np.flatnonzero(np.any(d_left != 0, axis=1)).tolist())
        moved_right = set(image[np.flatnonzero(np.any(d_right != 0, axis=1))].tolist())
        assert moved_left == moved_right, (left, right)
        tol = 1e-6 * size + 10 * asymmetry
        np.testing.assert_allclose(
            d_left, d_right[image] * flip, atol=tol, err_msg=f"{left}/{right}"
        )


def test_raise_inner_eyebrows_named_case() -> None:
    """The brief's example: raise_l_i_eyebrow (31) vs raise_r_i_eyebrow (32)."""
    face = _face(Mode.ROBUST)
    image, _ = _mirror_map(face)
    d31 = face.deform({31: 400.0})
    d32 = face.deform({32: 400.0})
    l_brow, r_brow = face.feature_point_vertex("4.1"), face.feature_point_vertex("4.2")
    assert image[l_brow] == r_brow
    assert d31[l_brow, 1] > 0
    assert d32[r_brow, 1] > 0
    assert not np.any(d31[r_brow])
    assert not np.any(d32[l_brow])
    np.testing.assert_allclose(
        np.linalg.norm(d31, axis=1), np.linalg.norm(d32[image], axis=1), atol=1e-6
    )
