"""Meshes too large to animate are refused before they are parsed or flattened, with the file
and the count named; the count is read from what each format declares. Also: OFF loads with
its vertex order, and an OBJ whose trailing unused vertices trimesh drops says so."""

from __future__ import annotations

import logging
import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh

from server.core.mesh import load_mesh
from server.core.mesh_budget import MAX_FACE_VERTICES, declared_vertices
from server.errors import MeshError

TETRA_V = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n"
TETRA_F = "f 1 2 3\nf 1 3 4\nf 1 4 2\nf 2 4 3\n"


def _obj(tmp_path: Path, vertices: int) -> Path:
    path = tmp_path / "many.obj"
    extra = "".join(f"v {i} 0 0\n" for i in range(vertices - 4))
    path.write_text(TETRA_V + extra + TETRA_F)
    return path


def test_an_obj_over_the_budget_is_refused_before_it_is_parsed(tmp_path: Path) -> None:
    path = _obj(tmp_path, 12)
    with pytest.raises(MeshError, match=r"many\.obj: 12 vertices is more than a face may have"):
        load_mesh(path, max_vertices=11)
    assert load_mesh(path, max_vertices=12).vertex_count == 12


def test_a_gltf_whose_instances_flatten_past_the_budget_is_refused(tmp_path: Path) -> None:
    # One small geometry placed by 300 scene nodes: a tiny file, a big mesh once flattened.
    piece = trimesh.creation.icosphere(subdivisions=2)  # 162 vertices
    scene = trimesh.Scene()
    for i in range(300):
        transform = np.eye(4)
        transform[0, 3] = 3.0 * i
        scene.add_geometry(piece, geom_name="piece", node_name=f"n{i}", transform=transform)
    path = tmp_path / "instanced.glb"
    path.write_bytes(scene.export(file_type="glb"))  # type: ignore[no-untyped-call]
    assert path.stat().st_size < 100_000  # 48,600 vertices would be ~1.2 MB flat
    with pytest.raises(MeshError, match=r"48,600 vertices once flattened"):
        load_mesh(path, max_vertices=10_000)
    assert load_mesh(path, max_vertices=48_600).vertex_count == 48_600


def test_ply_off_and_stl_declare_their_counts(tmp_path: Path) -> None:
    tetra = trimesh.Trimesh(
        vertices=[[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]],
        faces=[[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]],
        process=False,
    )
    for suffix in ("ply", "off"):
        path = tmp_path / f"t.{suffix}"
        data = tetra.export(file_type=suffix)
        path.write_bytes(data.encode() if isinstance(data, str) else bytes(data))
        assert declared_vertices(path) == 4, suffix
    stl = tmp_path / "t.stl"
    stl.write_bytes(b"\0" * 80 + struct.pack("<I", 4) + b"\0" * 50 * 4)
    assert declared_vertices(stl) == 12
    assert MAX_FACE_VERTICES >= 1_000_000  # the bench's largest face still loads


def test_off_loads_with_its_vertex_order(tmp_path: Path) -> None:
    path = tmp_path / "t.off"
    path.write_text("OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n0 0 5\n3 0 1 2\n3 0 2 3\n")
    mesh = load_mesh(path)
    assert mesh.vertices.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 5]]
    assert mesh.faces.tolist() == [[0, 1, 2], [0, 2, 3]]


def test_trailing_vertices_an_obj_loses_are_reported(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "vt.obj"
    uv = "vt 0 0\nvt 1 0\nvt 0 1\n"
    path.write_text(TETRA_V + "v 9 9 9\nv 8 8 8\n" + uv + "f 1/1 2/2 3/3\nf 1/1 3/3 4/1\n")
    with caplog.at_level(logging.WARNING):
        mesh = load_mesh(path)
    assert mesh.vertex_count == 4
    assert "2 of its 6 vertices come after the last one a face uses" in caplog.text
