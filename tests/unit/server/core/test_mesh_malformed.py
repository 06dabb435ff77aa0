"""Malformed meshes get a MeshError saying what is wrong (STL sizes, OBJ face lines), and valid
binary/ASCII STL and mixed OBJ faces still load."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from server.core.mesh import load_mesh
from server.errors import MeshError

ASCII_STL = (
    b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\n"
    b"endloop\nendfacet\nendsolid x\n"
)
OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\n"


def _binary_stl(triangles: int) -> bytes:
    header = b"binary".ljust(80, b" ") + struct.pack("<I", triangles)
    rows = []
    for t in range(triangles):
        corners = (0.0, 0.0, float(t), 1.0, 0.0, float(t), 0.0, 1.0, float(t))
        rows.append(struct.pack("<12fH", 0.0, 0.0, 1.0, *corners, 0))
    return header + b"".join(rows)


def test_valid_binary_and_ascii_stl_still_load(tmp_path: Path) -> None:
    binary = tmp_path / "b.stl"
    binary.write_bytes(_binary_stl(2))
    assert load_mesh(binary).face_count == 2
    ascii_stl = tmp_path / "a.stl"
    ascii_stl.write_bytes(ASCII_STL)
    assert load_mesh(ascii_stl).face_count == 1


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (
            _binary_stl(2)[:-7],
            "declares 2 triangles (84 + 50 x 2 = 184 bytes) but the file has 177",
        ),
        (_binary_stl(1)[:80] + struct.pack("<I", 2**31) + _binary_stl(1)[84:], "2147483648"),
        (b"\x01\x02garbage", "9 bytes is shorter than the 84-byte header"),
        (b"solid caf\xe9\n" + bytes(200), "not UTF-8 text (byte 0xe9 at offset 9)"),
    ],
    ids=["truncated", "2^31 triangles", "tiny garbage", "solid but not text"],
)
def test_malformed_stl_says_what_is_wrong(tmp_path: Path, content: bytes, expected: str) -> None:
    path = tmp_path / "m.stl"
    path.write_bytes(content)
    with pytest.raises(MeshError) as info:
        load_mesh(path)
    message = str(info.value)
    assert message.startswith(f"{path}: "), message
    assert expected in message, message
    assert "module" not in message.lower()


def test_obj_face_line_with_two_vertices_names_the_line(tmp_path: Path) -> None:
    path = tmp_path / "cut.obj"
    path.write_text(OBJ.replace("f 1 2 3", "f 1/1 2/2"), encoding="utf-8")
    with pytest.raises(MeshError, match=r"cut\.obj: line 5: face has 2 vertex references"):
        load_mesh(path)


def test_obj_quads_and_triangles_still_load(tmp_path: Path) -> None:
    path = tmp_path / "quad.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n", encoding="utf-8")
    assert load_mesh(path).face_count == 2


@pytest.mark.parametrize(
    ("name", "content", "expected"),
    [
        ("head.obj", b"\x89PNG\r\n\x1a\n" + bytes(40), "is a PNG image, not an OBJ mesh; an image"),
        ("head.obj", b"\xff\xd8\xff\xe0" + bytes(40), "is a JPEG image, not an OBJ mesh"),
        (
            "head.obj",
            b"ply\nformat ascii 1.0\n",
            "is a PLY mesh, not an OBJ mesh; rename it to .ply",
        ),
        ("head.gltf", b"glTF\x02\x00\x00\x00" + bytes(40), "rename it to .glb"),
        ("head.off", b"\x01\x02\x00\x00" * 10, "is a binary file, not an OFF mesh; give the"),
    ],
)
def test_binary_content_in_a_text_mesh_says_what_the_file_is(
    tmp_path: Path, name: str, content: bytes, expected: str
) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(MeshError) as info:
        load_mesh(path)
    message = str(info.value)
    assert message.startswith(f"{path}: "), message
    assert expected in message, message
    assert "UTF-8" not in message


def test_a_latin1_obj_is_still_told_to_be_saved_as_utf8(tmp_path: Path) -> None:
    path = tmp_path / "face.obj"
    path.write_bytes(("# caf\u00e9\n" + OBJ).encode("latin-1"))
    with pytest.raises(MeshError, match=r"not UTF-8 text \(byte 0xe9 at offset 5\); save the file"):
        load_mesh(path)
