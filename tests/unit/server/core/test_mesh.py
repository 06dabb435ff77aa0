"""server.core.mesh: loading keeps vertex order, bad files give errors naming file and item."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from server.core.mesh import Mesh, load_mesh, write_obj
from server.errors import MeshError


def _tetra() -> Mesh:
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], dtype=np.int64)
    return Mesh(vertices=v, faces=f, source="tetra")


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def test_greta_head_keeps_unused_corner_vertices(realdata: Path) -> None:
    mesh = load_mesh(realdata / "meshes/greta_head/greta_head.obj")
    assert mesh.vertex_count == 4631
    assert mesh.face_count == 9138
    # OBJ vertices 1-8 are bounding-box corners no face uses; indices must not shift.
    assert not np.isin(np.arange(8), mesh.faces).any()
    assert np.allclose(np.abs(mesh.vertices[:8]).max(axis=1), 50.0, atol=1e-3)
    # vertex 11 is the left inner lip corner 2.4 in greta_FDPs.txt (x = +5.09)
    assert mesh.vertices[11] == pytest.approx([5.09, -15.06, 16.97], abs=0.02)
    assert mesh.component_count() == 1
    assert [len(loop) for loop in mesh.boundary_loops()] == [34, 28, 25, 25]
    assert mesh.face_normals_point_inward()


def test_canonical_obj_uvs(realdata: Path) -> None:
    mesh = load_mesh(realdata / "meshes/mediapipe_canonical_face/canonical_face_model.obj")
    assert (mesh.vertex_count, mesh.face_count) == (468, 898)
    assert mesh.uvs is not None
    assert mesh.uvs.shape == (468, 2)
    assert mesh.vertices.dtype == np.float64
    assert mesh.faces.dtype == np.int64
    # mouth and eyes are closed: the face oval is the only opening
    assert [len(loop) for loop in mesh.boundary_loops()] == [36]


@pytest.mark.parametrize("suffix", [".ply", ".stl", ".glb", ".obj"])
def test_round_trip_formats(tmp_path: Path, suffix: str) -> None:
    src = _tetra()
    tm = trimesh.Trimesh(src.vertices, src.faces, process=False)
    path = tmp_path / f"t{suffix}"
    tm.export(path)
    mesh = load_mesh(path)
    assert mesh.face_count == 4
    if suffix != ".stl":  # STL stores triangles, not shared vertices
        assert mesh.vertex_count == 4
        assert np.allclose(mesh.vertices, src.vertices)
    assert mesh.source == str(path)


@pytest.mark.parametrize("with_uvs", [False, True])
def test_write_obj_round_trips_in_one_file(tmp_path: Path, with_uvs: bool) -> None:
    src = _tetra()
    if with_uvs:
        src.uvs = np.array([[0, 0], [1, 0], [0, 1], [0.25, 0.75]], dtype=np.float32)
    path = tmp_path / "t.obj"
    write_obj(src, path)
    back = load_mesh(path)
    np.testing.assert_allclose(back.vertices, src.vertices, atol=1e-8)
    np.testing.assert_array_equal(back.faces, src.faces)
    if with_uvs:
        assert back.uvs is not None
        assert src.uvs is not None
        np.testing.assert_array_equal(back.uvs, src.uvs)
    else:
        assert back.uvs is None
    assert [p.name for p in tmp_path.iterdir()] == ["t.obj"]
    assert "mtllib" not in path.read_text(encoding="utf-8")


def test_glb_scene_records_submesh_ranges(tmp_path: Path) -> None:
    a = trimesh.Trimesh(_tetra().vertices, _tetra().faces, process=False)
    b = trimesh.Trimesh(_tetra().vertices + 5.0, _tetra().faces, process=False)
    scene = trimesh.Scene()
    scene.add_geometry(a, geom_name="Head")
    scene.add_geometry(b, geom_name="LeftEye")
    path = tmp_path / "scene.glb"
    scene.export(path)  # type: ignore[no-untyped-call]
    mesh = load_mesh(path)
    assert mesh.vertex_count == 8
    assert mesh.face_count == 8
    assert set(mesh.submeshes) == {"Head", "LeftEye"}
    eye = mesh.submeshes["LeftEye"]
    assert len(eye) == 4
    assert np.allclose(mesh.vertices[eye].min(axis=0), 5.0)
    assert mesh.component_count() == 2


def test_not_a_mesh(tmp_path: Path) -> None:
    path = _write(tmp_path / "notes.obj", "hello, this is not a mesh\n")
    with pytest.raises(MeshError, match=r"notes\.obj.*not a mesh"):
        load_mesh(path)


def test_garbage_ply(tmp_path: Path) -> None:
    path = tmp_path / "x.ply"
    path.write_bytes(b"\x00\x01garbage")
    with pytest.raises(MeshError, match=r"x\.ply"):
        load_mesh(path)


def test_point_cloud_is_not_a_mesh(tmp_path: Path) -> None:
    path = _write(tmp_path / "pts.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(MeshError, match=r"pts\.obj.*not a triangle mesh"):
        load_mesh(path)


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
def test_non_finite_vertex_named(tmp_path: Path, bad: str) -> None:
    text = f"v 0 0 0\nv 1 0 0\nv {bad} 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\n"
    path = _write(tmp_path / "nan.obj", text)
    with pytest.raises(MeshError, match=r"nan\.obj: vertex 2 \(0-based\) has a non-finite"):
        load_mesh(path)


def test_face_out_of_range_in_file(tmp_path: Path) -> None:
    path = _write(tmp_path / "bad.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 9\n")
    with pytest.raises(MeshError, match=r"bad\.obj: line 5: face refers to vertex 9"):
        load_mesh(path)


def test_face_out_of_range_in_arrays() -> None:
    with pytest.raises(MeshError, match=r"face 1 refers to vertex \[0, 1, 7\]"):
        Mesh(vertices=np.zeros((3, 3)), faces=np.array([[0, 1, 2], [0, 1, 7]]), source="arr")


def test_missing_and_unsupported(tmp_path: Path) -> None:
    with pytest.raises(MeshError, match="no such mesh file"):
        load_mesh(tmp_path / "absent.obj")
    with pytest.raises(MeshError, match="unsupported mesh format"):
        load_mesh(_write(tmp_path / "face.fbx", "x"))


def test_empty_mesh_rejected() -> None:
    with pytest.raises(MeshError, match="empty"):
        Mesh(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), dtype=np.int64))


def test_topology_queries() -> None:
    m = _tetra()
    assert m.edges_unique().tolist() == [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]
    assert m.boundary_loops() == []  # closed
    opened = m.without_faces([3])
    assert opened.face_count == 3
    assert opened.vertex_count == 4
    assert sorted(opened.boundary_loops()[0].tolist()) == [1, 2, 3]
    assert m.surface_distance(0, 1) == pytest.approx(1.0)
    idx, dist = m.nearest_vertices(np.array([[0.9, 0.1, 0.0]]))
    assert idx.tolist() == [1]
    assert dist[0] == pytest.approx(np.hypot(0.1, 0.1))
    assert not m.face_normals_point_inward()
    flipped = Mesh(vertices=m.vertices, faces=m.faces[:, ::-1], source="flipped")
    assert flipped.face_normals_point_inward()


def test_nearest_skips_unused_vertices() -> None:
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5]], dtype=np.float64)
    m = Mesh(vertices=v, faces=np.array([[0, 1, 2]]), source="m")
    idx, _ = m.nearest_vertices(np.array([[5.0, 5.0, 5.0]]))
    assert idx.tolist() != [3]
    assert m.bbox_diagonal == pytest.approx(np.sqrt(2))
