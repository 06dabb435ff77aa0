"""Textured meshes keep their material image and UVs per corner (seams kept, vertices not split)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from server.core.mesh import load_mesh


def _textured_obj(folder: Path) -> Path:
    from PIL import Image

    Image.new("RGB", (4, 4), (200, 40, 20)).save(folder / "skin.png")
    (folder / "head.mtl").write_text("newmtl skin\nKd 1 1 1\nmap_Kd skin.png\n", encoding="utf-8")
    obj = folder / "head.obj"
    obj.write_text(
        "mtllib head.mtl\nusemtl skin\n"
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvt 0.5 0.5\n"
        # vertex 1 (0-based 0) has two UVs: a seam
        "f 1/1 2/2 3/3\nf 1/5 3/3 4/4\n",
        encoding="utf-8",
    )
    return obj


def test_a_textured_obj_keeps_its_vertices_its_image_and_its_seam(tmp_path: Path) -> None:
    mesh = load_mesh(_textured_obj(tmp_path))
    assert mesh.vertex_count == 4
    assert mesh.texture is not None
    assert mesh.texture.media_type == "image/png"
    assert mesh.texture.pixels()[0, 0].tolist() == [200, 40, 20]
    assert mesh.corner_uvs is not None
    assert mesh.corner_uvs.shape == (2, 3, 2)
    assert np.allclose(mesh.corner_uvs[0, 0], [0, 0])
    assert np.allclose(mesh.corner_uvs[1, 0], [0.5, 0.5])


def test_a_mesh_without_a_material_has_no_texture(tmp_path: Path) -> None:
    obj = tmp_path / "plain.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", encoding="utf-8")
    mesh = load_mesh(obj)
    assert mesh.texture is None
    assert mesh.corner_uvs is None


def test_a_glb_base_colour_texture_is_kept_with_uvs_per_corner(tmp_path: Path) -> None:
    import trimesh
    from PIL import Image

    image = Image.new("RGB", (8, 8), (10, 200, 30))
    material = trimesh.visual.material.PBRMaterial(baseColorTexture=image)  # type: ignore[no-untyped-call]
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float64)
    quad = trimesh.Trimesh(
        np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float64),
        np.array([[0, 1, 2], [0, 2, 3]]),
        visual=trimesh.visual.TextureVisuals(uv=uv, material=material),  # type: ignore[no-untyped-call]
        process=False,
    )
    path = tmp_path / "head.glb"
    data = quad.export(file_type="glb")
    assert isinstance(data, bytes)
    path.write_bytes(data)
    mesh = load_mesh(path)
    assert mesh.vertex_count == 4
    assert mesh.texture is not None
    assert (mesh.texture.width, mesh.texture.height) == (8, 8)
    assert mesh.texture.pixels()[4, 4].tolist() == [10, 200, 30]
    assert mesh.corner_uvs is not None
    # glTF's v runs down the image; the mesh keeps OBJ's (v up), as trimesh reads it
    np.testing.assert_allclose(mesh.corner_uvs[1], uv[[0, 2, 3]])


def test_a_textured_copy_written_with_its_material_loads_back_the_same(tmp_path: Path) -> None:
    from server.core.mesh import write_obj

    mesh = load_mesh(_textured_obj(tmp_path))
    out = tmp_path / "copy" / "head.mesh.obj"
    out.parent.mkdir()
    written = write_obj(mesh, out, material=True)
    assert [p.name for p in written] == ["head.mesh.obj", "head.mesh.mtl", "head.mesh.png"]
    back = load_mesh(out)
    np.testing.assert_array_equal(back.faces, mesh.faces)
    assert back.texture is not None
    assert mesh.texture is not None
    assert back.texture.data == mesh.texture.data
    assert back.corner_uvs is not None
    assert mesh.corner_uvs is not None
    np.testing.assert_array_equal(back.corner_uvs, mesh.corner_uvs)  # the seam survives


def test_an_obj_whose_material_file_is_missing_has_no_texture(tmp_path: Path) -> None:
    obj = _textured_obj(tmp_path)
    (tmp_path / "head.mtl").unlink()
    mesh = load_mesh(obj)  # trimesh puts a four-pixel stand-in image there
    assert mesh.texture is None
    assert mesh.corner_uvs is None


def test_an_obj_texture_keeps_its_image_files_bytes(tmp_path: Path) -> None:
    import io

    from PIL import Image

    buffer = io.BytesIO()
    Image.new("RGB", (16, 8), (30, 60, 90)).save(buffer, format="JPEG", quality=75)
    jpeg = buffer.getvalue()
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "skin.jpg").write_bytes(jpeg)
    (tmp_path / "head.mtl").write_text("newmtl skin\nmap_Kd maps/skin.jpg\n", encoding="utf-8")
    obj = tmp_path / "head.obj"
    obj.write_text(
        "mtllib head.mtl\nusemtl skin\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n"
        "f 1/1 2/2 3/3\n",
        encoding="utf-8",
    )
    mesh = load_mesh(obj)
    assert mesh.texture is not None
    assert mesh.texture.media_type == "image/jpeg"
    assert mesh.texture.data == jpeg  # not decoded and encoded again
    assert (mesh.texture.width, mesh.texture.height) == (16, 8)


def test_a_windows_path_in_the_material_finds_the_image_beside_it(tmp_path: Path) -> None:
    obj = _textured_obj(tmp_path)
    (tmp_path / "head.mtl").write_text(
        "newmtl skin\nKd 1 1 1\nmap_Kd C:\\Users\\artist\\textures\\skin.png\n", encoding="utf-8"
    )
    mesh = load_mesh(obj)
    assert mesh.texture is not None
    assert mesh.texture.data == (tmp_path / "skin.png").read_bytes()
    assert mesh.corner_uvs is not None
    assert mesh.corner_uvs.shape == (2, 3, 2)
