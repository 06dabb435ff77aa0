"""The built-in demo face: the shipped geometry (equal to the npm bundle's), opening mouth and eyes,
its verified FDP."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from protocol.faps import Fapu
from protocol.feature_points import FeaturePoint, fp
from server.core.demo import face as demo
from server.core.demo import mediapipe_package as npm
from server.core.fdp.check import PLAUSIBLE_RATIOS
from server.core.fdp.model import compute_fapu0
from server.core.mesh import Mesh, load_mesh
from server.errors import MeshError
from tests.support.paths import ROOT

# The one change made to the proposed MediaPipe map (``spec_dir``'s copy; docs/FDP.md, the demo
# face): MPEG-4 8.9 is the *right* Cupid's-bow peak and 8.10 the left one; the map had them the
# other way round. client/tracking/mediapipe_fdp_map.tsv ships with the change made.
MAP_CHANGES = {"8.9": 37, "8.10": 267}
OFF_MESH = {"3.5", "3.6"}  # pupils: landmarks 473/468 exist only with refine_landmarks


@pytest.fixture(scope="module")
def package() -> Path:
    pkg = ROOT / "client" / "web" / npm.PACKAGE_SUBDIR
    if not (pkg / npm.DATA_FILE).is_file():
        pytest.skip(f"{pkg} is absent: run `make install`")
    return pkg


@pytest.fixture(scope="module")
def canonical() -> Mesh:
    return demo.canonical_mesh()


@pytest.fixture(scope="module")
def opened() -> Mesh:
    return demo.demo_mesh()


def test_loader_script_is_parsed(package: Path) -> None:
    start, end = npm.find_entry((package / npm.LOADER_FILE).read_text())
    assert (start, end) == (3737848, 3757224)  # the range the npm package's loader lists


def test_shipped_geometry_is_the_npm_packages(package: Path, canonical: Mesh) -> None:
    decoded = npm.mesh_from_package(package)
    assert np.array_equal(decoded.vertices, canonical.vertices)
    assert np.array_equal(decoded.faces, canonical.faces)
    assert decoded.uvs is not None
    assert canonical.uvs is not None
    assert np.array_equal(decoded.uvs, canonical.uvs)


def test_a_damaged_shipped_archive_says_reinstall() -> None:
    import io

    buf = io.BytesIO()
    np.savez(buf, vertices=np.zeros((3, 5), "<f4"), faces=np.zeros((1, 3), "<u4"))
    with pytest.raises(MeshError, match="reinstall facecast"):
        demo.canonical_mesh_arrays(buf.getvalue())


def test_find_entry_rejects_bad_metadata() -> None:
    with pytest.raises(MeshError, match="no loadPackage"):
        npm.find_entry("var x = 1;")
    js = 'loadPackage({"files": [{"filename": "/a/b.bin", "start": 0, "end": 9}]});'
    with pytest.raises(MeshError, match="lists 0 entries"):
        npm.find_entry(js)
    bad = js.replace("b.bin", npm.ENTRY_NAME).replace('"end": 9', '"end": 0')
    with pytest.raises(MeshError, match="bad byte range"):
        npm.find_entry(bad)


def test_decoded_mesh_equals_realdata_obj(canonical: Mesh, realdata: Path) -> None:
    obj = load_mesh(realdata / "meshes/mediapipe_canonical_face/canonical_face_model.obj")
    assert (canonical.vertex_count, canonical.face_count) == (468, 898)
    assert np.allclose(canonical.vertices, obj.vertices, atol=1e-5)
    assert np.array_equal(canonical.faces, obj.faces)
    assert obj.uvs is not None
    assert canonical.uvs is not None
    assert np.allclose(canonical.uvs, obj.uvs, atol=1e-5)


def test_protobuf_decoder_on_handmade_message() -> None:
    import struct

    def varint(n: int) -> bytes:
        out = bytearray()
        while True:
            b = n & 0x7F
            n >>= 7
            out.append(b | (0x80 if n else 0))
            if not n:
                return bytes(out)

    floats = struct.pack("<10f", 0, 1, 2, 0.5, 0.5, 3, 4, 5, 0.25, 0.75)
    idx = varint(0) + varint(1) + varint(300)  # 300 needs two varint bytes
    mesh3d = b"\x08\x01" + b"\x1a" + varint(len(floats)) + floats + b"\x22" + varint(len(idx)) + idx
    blob = b"\x0a" + varint(len(mesh3d)) + mesh3d + b"\x12\x00"
    vertices, uvs, faces = npm.decode_canonical_mesh(blob)
    assert vertices.tolist() == [[0, 1, 2], [3, 4, 5]]
    assert uvs.tolist() == [[0.5, 0.5], [0.25, 0.75]]
    assert faces.tolist() == [[0, 1, 300]]
    with pytest.raises(MeshError, match="expected one canonical_mesh"):
        npm.decode_canonical_mesh(b"\x12\x00")


def test_a_folder_without_the_npm_package_is_named(tmp_path: Path) -> None:
    with pytest.raises(MeshError, match=r"not found: is .* an installed @mediapipe/face_mesh"):
        npm.mesh_from_package(tmp_path)


def test_aperture_faces_match_realdata(canonical: Mesh, realdata: Path) -> None:
    groups = json.loads(
        (realdata / "meshes/mediapipe_canonical_face/landmark_groups.json").read_text()
    )
    expected = groups["aperture_triangles"]
    rings = demo.aperture_rings()
    assert canonical.aperture_faces([rings[0]]).tolist() == sorted(expected["mouth"])
    assert canonical.aperture_faces([rings[1]]).tolist() == sorted(expected["left_eye"])
    assert canonical.aperture_faces([rings[2]]).tolist() == sorted(expected["right_eye"])


def test_rings_are_mediapipe_contours(realdata: Path) -> None:
    groups = json.loads(
        (realdata / "meshes/mediapipe_canonical_face/landmark_groups.json").read_text()
    )
    g = groups["groups"]

    def loop_edges(ring: tuple[int, ...]) -> set[frozenset[int]]:
        return {frozenset((ring[i], ring[(i + 1) % len(ring)])) for i in range(len(ring))}

    lips = {frozenset(e) for e in g["FACEMESH_LIPS"]["edges"]}
    assert loop_edges(demo.INNER_LIP_RING) <= lips
    assert loop_edges(demo.LEFT_EYE_RING) == {frozenset(e) for e in g["FACEMESH_LEFT_EYE"]["edges"]}
    assert loop_edges(demo.RIGHT_EYE_RING) == {
        frozenset(e) for e in g["FACEMESH_RIGHT_EYE"]["edges"]
    }


def test_opened_demo_mesh(opened: Mesh) -> None:
    assert (opened.vertex_count, opened.face_count) == (468, 852)
    loops = opened.boundary_loops()
    assert [len(loop) for loop in loops] == [36, 20, 16, 16]
    assert sorted(loops[1].tolist()) == sorted(demo.INNER_LIP_RING)
    assert opened.component_count() == 1
    assert opened.uvs is not None


def test_demo_fdp_matches_the_map_with_documented_changes(opened: Mesh, spec_dir: Path) -> None:
    fdp = demo.demo_fdp(opened)
    rows = (spec_dir / "mediapipe_fdp_map.tsv").read_text().splitlines()[1:]
    table = {r.split("\t")[0]: int(r.split("\t")[1]) for r in rows}
    table.update(MAP_CHANGES)
    on_mesh = {k: v for k, v in table.items() if k not in OFF_MESH}
    assert {k.label: p.vertex for k, p in fdp.points.items()} == on_mesh
    assert set(fdp.reference_points) == {fp("3.5"), fp("3.6")}


def test_demo_fdp_geometry(opened: Mesh) -> None:
    fdp = demo.demo_fdp(opened)
    v = opened.vertices

    def at(label: str) -> np.ndarray:
        pos = fdp.position(label, v)
        assert pos is not None, label
        return pos

    for key, p in fdp.points.items():
        x = v[p.vertex][0]
        if key.side:
            assert np.sign(x) == key.side, f"{key} at x={x}"
            assert key.mirror in fdp.points
            # the canonical face is exactly symmetric: twins mirror each other
            assert np.allclose(v[fdp.points[key.mirror].vertex], v[p.vertex] * [-1, 1, 1])
        else:
            assert x == pytest.approx(0.0, abs=1e-6), key
    for up, low in (
        ("2.2", "2.3"),
        ("8.1", "8.2"),
        ("3.1", "3.3"),
        ("3.2", "3.4"),
        ("9.15", "8.1"),
    ):
        assert at(up)[1] > at(low)[1], (up, low)
    inner = set(demo.INNER_LIP_RING)
    for label in ("2.2", "2.3", "2.4", "2.5", "2.6", "2.7", "2.8", "2.9"):
        assert fdp.vertex(label) in inner, label
    for label in ("3.1", "3.3", "3.7", "3.11"):
        assert fdp.vertex(label) in demo.LEFT_EYE_RING, label
    for label in ("3.2", "3.4", "3.8", "3.12"):
        assert fdp.vertex(label) in demo.RIGHT_EYE_RING, label
    # Cupid's bow peaks are the highest points of the outer upper lip
    assert at("8.10")[0] > 0 > at("8.9")[0]
    assert at("8.10")[1] > at("8.1")[1]
    # nose tip is the most anterior vertex, chin bottom the lowest on the midline
    assert fdp.vertex("9.3") == int(np.argmax(v[:, 2]))
    assert fdp.vertex("2.1") == int(np.argmin(np.where(np.abs(v[:, 0]) < 1e-6, v[:, 1], np.inf)))
    # pupils: centroid of the eye rings
    assert np.allclose(at("3.5"), v[list(demo.LEFT_EYE_RING)].mean(axis=0), atol=1e-5)
    assert np.allclose(at("3.6"), v[list(demo.RIGHT_EYE_RING)].mean(axis=0), atol=1e-5)


def test_demo_fapu_and_pivot(opened: Mesh) -> None:
    fdp = demo.demo_fdp(opened)
    fapu = compute_fapu0(fdp, opened.vertices)
    assert set(fapu) == {Fapu.IRISD, Fapu.ES, Fapu.ENS, Fapu.MNS, Fapu.MW}
    assert 5.5 < fapu[Fapu.ES] < 7.0  # cm: adult pupil distance
    assert 4.0 < fapu[Fapu.MW] < 6.0
    for (num, den), (lo, hi) in PLAUSIBLE_RATIOS.items():
        assert lo <= fapu[num] / fapu[den] <= hi
    assert not fdp.head_pivot_estimated  # shipped in the file
    assert fdp.head_pivot is not None
    x, y, z = fdp.head_pivot
    assert x == 0.0
    assert y == pytest.approx(opened.vertices[fdp.vertex("9.15")][1], abs=1e-3)
    assert z < opened.vertices[:, 2].min() + 1.0  # behind the face
    assert fdp.rigid_parts == []  # no eyeballs, teeth or tongue in the canonical face
    assert FeaturePoint(7, 1) not in fdp.points
