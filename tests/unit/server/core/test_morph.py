"""Morphing a generic face onto target feature points (paper §3.1) and ``facecast morph``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from protocol.feature_points import FeaturePoint
from protocol.rotations import axis_rotation
from server.core.fdp.model import Fdp
from server.core.mesh import Mesh
from server.core.morph import fit_similarity, morph
from server.errors import FdpError, MeshError


@pytest.fixture(scope="module")
def demo() -> tuple[Mesh, Fdp]:
    from server.core.demo.face import demo_fdp, demo_mesh

    try:
        mesh = demo_mesh()
    except MeshError as exc:
        pytest.skip(str(exc))
    return mesh, demo_fdp(mesh)


ROT = axis_rotation(1, 0.4) @ axis_rotation(0, -0.2)
SHIFT = np.array([3.0, -1.0, 12.0])


def test_fit_similarity_recovers_a_known_transform() -> None:
    pts = np.random.default_rng(1).normal(size=(12, 3))
    dst = 1.7 * pts @ ROT.T + SHIFT
    sim = fit_similarity(pts, dst)
    assert sim.scale == pytest.approx(1.7)
    np.testing.assert_allclose(sim.rotation, ROT, atol=1e-12)
    np.testing.assert_allclose(sim.apply(pts), dst, atol=1e-12)
    np.testing.assert_allclose(sim.inverse().apply(dst), pts, atol=1e-12)


def _targets(mesh: Mesh, fdp: Fdp, bulge: float) -> dict[FeaturePoint, np.ndarray]:
    """The demo FPs, with a wider jaw and fuller lips, seen through a similarity."""
    out = {}
    for fp, p in fdp.points.items():
        pos = mesh.vertices[p.vertex].copy()
        if fp.group in (2, 8):
            pos[0] *= 1.0 + bulge
            pos[2] += bulge
        out[fp] = 2.0 * pos @ ROT.T + SHIFT
    return out


def test_morph_puts_every_fp_on_its_target(demo: tuple[Mesh, Fdp]) -> None:
    mesh, fdp = demo
    targets = _targets(mesh, fdp, 0.15)
    result = morph(mesh, fdp, targets)
    assert len(result.matched) == len(fdp.points)
    assert result.residual.max() < 1e-9
    assert result.alignment.scale == pytest.approx(0.5, rel=0.05)
    assert result.mesh.vertex_count == mesh.vertex_count
    assert np.array_equal(result.mesh.faces, mesh.faces)
    # Away from the mouth, the shape is the generic one seen through the same similarity.
    forehead = fdp.points[FeaturePoint(11, 1)].vertex
    np.testing.assert_allclose(
        result.mesh.vertices[forehead], 2.0 * mesh.vertices[forehead] @ ROT.T + SHIFT, atol=1e-3
    )


def test_pure_similarity_target_is_a_pure_similarity(demo: tuple[Mesh, Fdp]) -> None:
    mesh, fdp = demo
    result = morph(mesh, fdp, _targets(mesh, fdp, 0.0))
    np.testing.assert_allclose(result.mesh.vertices, 2.0 * mesh.vertices @ ROT.T + SHIFT, atol=1e-9)
    assert result.fit_rms < 1e-9


def test_partial_target_leaves_unmatched_fps_free(demo: tuple[Mesh, Fdp]) -> None:
    mesh, fdp = demo
    targets = {fp: pos for fp, pos in _targets(mesh, fdp, 0.1).items() if fp.group != 4}
    result = morph(mesh, fdp, targets)
    assert FeaturePoint(4, 1) not in result.matched
    assert result.residual.max() < 1e-9


def test_too_few_targets(demo: tuple[Mesh, Fdp]) -> None:
    mesh, fdp = demo
    with pytest.raises(FdpError, match="at least 3"):
        morph(mesh, fdp, {FeaturePoint(2, 1): np.zeros(3)})


def test_cli_morph_writes_a_mesh(demo: tuple[Mesh, Fdp], tmp_path: Path) -> None:
    from server.cli.main import main
    from server.core.mesh import load_mesh

    mesh, fdp = demo
    targets = _targets(mesh, fdp, 0.1)
    doc = {
        "format": "facecast-fdp/1",
        "points": {
            fp.label: {"position": pos.tolist(), "snap": False} for fp, pos in targets.items()
        },
    }
    target_file = tmp_path / "target.fdp.json"
    target_file.write_text(json.dumps(doc), encoding="utf-8")
    out = tmp_path / "new.obj"
    assert main(["morph", "demo", "--target", str(target_file), "--out", str(out)]) == 0
    new = load_mesh(out)
    assert new.vertex_count == mesh.vertex_count
    for fp, pos in targets.items():
        np.testing.assert_allclose(new.vertices[fdp.points[fp].vertex], pos, atol=1e-5)
    # the demo face has UVs: they come back, and nothing but the asked-for file is written
    assert mesh.uvs is not None
    assert new.uvs is not None
    np.testing.assert_array_equal(new.uvs, mesh.uvs)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new.obj", "target.fdp.json"]


def test_cli_weights_writes_cache_and_out(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from server.cli.main import main

    try:
        code = main(
            [
                "weights",
                "demo",
                "--cache-dir",
                str(tmp_path / "c"),
                "--out",
                str(tmp_path / "w.npz"),
            ]
        )
    except MeshError as exc:
        pytest.skip(str(exc))
    assert code == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert summary["vertices"] == 468
    assert summary["mode"] == "robust"
    assert set(summary["timings_ms"]) >= {"graph", "regions", "dijkstra", "weights", "total"}
    assert "feature points" in captured.err
    assert (tmp_path / "w.npz").is_file()
    assert len(list((tmp_path / "c").glob("*.npz"))) == 1


def test_rigid_parts_move_rigidly_with_the_skin() -> None:
    from tests.support.faces import synthetic_face

    face = synthetic_face()
    targets = {
        fp: face.mesh.vertices[p.vertex] + np.array([0.0, 0.0, 0.3 * (p.vertex % 3)])
        for fp, p in face.fdp.points.items()
    }
    result = morph(face.mesh, face.fdp, targets)
    assert result.residual.max() < 1e-9
    for part in face.fdp.rigid_parts:
        # Rigid up to the global alignment: every pairwise distance scales by 1 / scale.
        before = face.mesh.vertices[part.vertices]
        after = result.mesh.vertices[part.vertices]
        d0 = np.linalg.norm(before[:, None] - before[None], axis=2)
        d1 = np.linalg.norm(after[:, None] - after[None], axis=2)
        np.testing.assert_allclose(d1, d0 / result.alignment.scale, atol=1e-9)
        # ... and it follows the skin round its pivot (seen in the generic face's frame).
        from scipy.spatial import cKDTree

        moved = result.alignment.apply(result.mesh.vertices)
        skin = np.setdiff1d(
            np.unique(face.mesh.faces), np.concatenate([p.vertices for p in face.fdp.rigid_parts])
        )
        _, near = cKDTree(face.mesh.vertices[skin]).query(part.pivot, k=8)
        follow = (moved[skin[near]] - face.mesh.vertices[skin[near]]).mean(axis=0)
        assert np.linalg.norm(follow) > 1e-3
        np.testing.assert_allclose(
            moved[part.vertices] - before, np.tile(follow, (6, 1)), atol=1e-9
        )
