"""Two-scale weights (WeightParams.two_scale, docs/ALGORITHM.md §9.3): isolated FPs carry the
broad field, clustered FPs add their residual over a support set by their own spacing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from protocol.feature_points import FeaturePoint
from server.core.face import Face, face_fapu, skin_triangles
from server.core.weights.compute import compute_weights
from server.core.weights.params import Mode, WeightParams
from server.core.weights.tables import Weights
from server.errors import MeshError
from tests.support import lips as mouth
from tests.support.meshes import slit_grid

N = 21  # flat N x N unit grid


def _vid(x: int, y: int) -> int:
    return y * N + x


def _cluster_grid() -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]]:
    """A flat grid with 8 isolated FPs on its rim and mid-edges (10 apart) and a 3 x 3 cluster
    of FPs (1 apart) in the middle, with no FP in the ring between: the lip corners' case.

    Triangulation mirror-symmetric about both middle lines. FPs: 8 isolated, then 9 cluster.
    """
    xs, ys = np.meshgrid(np.arange(N, dtype=np.float64), np.arange(N, dtype=np.float64))
    verts = np.stack([xs.ravel(), ys.ravel(), np.zeros(N * N)], axis=1)
    tris = []
    for j in range(N - 1):
        for i in range(N - 1):
            a, b, c, d = _vid(i, j), _vid(i + 1, j), _vid(i, j + 1), _vid(i + 1, j + 1)
            same = (i < N // 2) == (j < N // 2)
            tris += [(a, b, d), (a, d, c)] if same else [(a, b, c), (b, d, c)]
    isolated = [_vid(x, y) for x in (0, 10, 20) for y in (0, 10, 20) if (x, y) != (10, 10)]
    cluster = [_vid(10 + dx, 10 + dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)]
    return verts, np.asarray(tris, dtype=np.int64), np.asarray(isolated + cluster)


@pytest.fixture(scope="module")
def cluster() -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]]:
    return _cluster_grid()


def _coef(w: Weights) -> NDArray[np.float64]:
    return np.asarray(w.tables[0].coef_matrix(w.fp_count).toarray())  # type: ignore[attr-defined]


@pytest.mark.parametrize("mode", [Mode.ROBUST, Mode.CONTINUOUS])
def test_two_scale_keeps_the_invariants(
    cluster: tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]], mode: Mode
) -> None:
    verts, tris, fps = cluster
    w = compute_weights(verts, tris, fps, params=WeightParams(mode, two_scale=True))
    rng = np.random.default_rng(0)
    d1, d2 = rng.normal(size=(2, fps.size, 3))
    out1, out2 = w.apply(d1), w.apply(d2)
    np.testing.assert_allclose(out1[fps], d1, atol=1e-12)  # interpolates at every FP
    np.testing.assert_allclose(w.apply(2.0 * d1 - d2), 2.0 * out1 - out2, atol=1e-12)
    assert not np.any(w.apply(np.zeros_like(d1)))
    # The isolated FPs cover the whole square: a partition of unity everywhere.
    np.testing.assert_allclose(_coef(w).sum(axis=1), 1.0, atol=1e-12)
    shift = np.tile([0.3, -0.2, 0.5], (fps.size, 1))
    np.testing.assert_allclose(w.apply(shift), shift[:1].repeat(len(verts), 0), atol=1e-12)


def test_cluster_motion_stays_near_the_cluster(
    cluster: tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]],
) -> None:
    verts, tris, fps = cluster
    plain = _coef(compute_weights(verts, tris, fps, params=WeightParams(Mode.ROBUST)))
    two = _coef(compute_weights(verts, tris, fps, params=WeightParams(Mode.ROBUST, two_scale=True)))
    ring = [_vid(10, 14), _vid(10, 6), _vid(14, 10), _vid(6, 10)]  # 3 beyond the cluster
    # Robust sizes the cluster's support by the isolated FPs 9 away: the ring follows it.
    assert np.all(plain[ring, 8:].sum(axis=1) > 0.85)
    # Two-scale: the cluster's residual support is 2 x its spacing (2 cells): the ring
    # moves with the isolated FPs only, and is the coarse field there.
    assert np.all(np.abs(two[ring, 8:]).sum(axis=1) < 1e-12)
    coarse = _coef(compute_weights(verts, tris, fps[:8], params=WeightParams(Mode.ROBUST)))
    np.testing.assert_allclose(two[ring, :8], coarse[ring], atol=1e-12)
    # Right next to the cluster the detail level still carries most of its motion.
    assert two[_vid(10, 12), 8:].sum() > 0.9


def test_two_scale_is_mirror_symmetric(
    cluster: tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]],
) -> None:
    verts, tris, fps = cluster
    coef = _coef(
        compute_weights(verts, tris, fps, params=WeightParams(Mode.ROBUST, two_scale=True))
    )
    x, y = verts[:, 0].astype(np.int64), verts[:, 1].astype(np.int64)
    mirror_v = y * N + (N - 1 - x)  # x -> 20 - x
    pos = {int(v): k for k, v in enumerate(fps)}
    mirror_fp = np.asarray([pos[int(mirror_v[v])] for v in fps])
    np.testing.assert_allclose(coef[mirror_v][:, mirror_fp], coef, atol=1e-12)


def test_evenly_spaced_fps_fall_back_to_the_plain_table() -> None:
    grid = slit_grid(bump=2.0)  # every FP about 4 from its nearest: none is a detail FP
    plain = compute_weights(grid.vertices, grid.triangles, grid.fps)
    two = compute_weights(
        grid.vertices, grid.triangles, grid.fps, params=WeightParams(two_scale=True)
    )
    np.testing.assert_array_equal(two.tables[0].coef, plain.tables[0].coef)
    np.testing.assert_array_equal(two.tables[0].columns, plain.tables[0].columns)


@pytest.fixture(scope="module")
def demo_two_scale() -> Face:
    from server.core.demo.face import demo_fdp, demo_mesh

    try:
        mesh = demo_mesh()
    except MeshError as exc:
        pytest.skip(str(exc))
    fdp = demo_fdp(mesh)
    fps = np.array([p.vertex for p in fdp.points.values()], dtype=np.int64)
    masks = np.array([p.mask for p in fdp.points.values()], dtype=np.bool_).reshape(-1, 3)
    params = WeightParams(Mode.ROBUST, two_scale=True)
    weights = compute_weights(mesh.vertices, skin_triangles(mesh, fdp), fps, masks, params)
    return Face(
        face_id="demo", mesh=mesh, fdp=fdp, weights=weights, fapu=face_fapu(fdp, mesh.vertices)
    )


def test_demo_lip_corner_ring_takes_less_of_the_corner(demo_two_scale: Face) -> None:
    """The skin just outside the lip corner (MediaPipe vertex 43, 0.7 cm below 8.4): robust
    gives it 96 % of the corner's motion, the tracked face moves it ~60 %."""
    face = demo_two_scale
    corner = face.feature_points.index(FeaturePoint.parse("8.4"))
    plain = Face.demo(Mode.ROBUST)
    v = 43
    two = _coef(face.weights)[v, corner]
    robust = _coef(plain.weights)[v, corner]
    assert robust > 0.9
    assert two < 0.7  # 0.52 measured


def test_demo_mouth_opening_leaves_the_upper_lip_still(demo_two_scale: Face) -> None:
    face = demo_two_scale
    d = face.deform(mouth.FRAME)
    lips = mouth.inner_lips(face)
    mouth.assert_upper_lip_still(face, lips, d)
    mouth.assert_upper_lip_still(face, mouth.Lips(mouth.upper_lip_band(face), []), d)
    low = mouth.lower_lip_motion(face, d)
    assert np.linalg.norm(d[lips.lower], axis=1).min() >= 0.5 * low


def test_cache_keys_and_restores_two_scale(
    cluster: tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]],
    tmp_path: Path,
) -> None:
    from server.core.cache import cached_weights, weights_key

    verts, tris, fps = cluster
    masks = np.ones((len(fps), 3), dtype=bool)
    plain, two = WeightParams(Mode.ROBUST), WeightParams(Mode.ROBUST, two_scale=True)
    assert weights_key(verts, tris, fps, masks, plain) != weights_key(
        verts, tris, fps, masks, two
    ), "a cache must never hand plain weights to a two-scale request"
    first, hit_first = cached_weights(verts, tris, fps, masks, two, tmp_path)
    again, hit_again = cached_weights(verts, tris, fps, masks, two, tmp_path)
    assert (hit_first, hit_again) == (False, True)
    assert again.params.two_scale
    np.testing.assert_array_equal(_coef(first), _coef(again))
