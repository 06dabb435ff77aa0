"""Malformed input files: ``.fap``, FDP (JSON, Xface XML, old-Greta txt), meshes.

Every malformed file must end in the package's root error type (``ProtocolError`` for ``.fap``,
``ServerError`` for FDP and meshes) with a message naming the file and the line or item — never
another exception, never a hang (per-test timeout), never memory out of proportion to the input
(tracemalloc peak; numpy reports its buffers to tracemalloc). The corpus is generated in
``tmp_path`` so that nothing binary lives in the repository.
"""

from __future__ import annotations

import io
import json
import random
import struct
import tracemalloc
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from protocol.errors import FapFileError, ProtocolError
from protocol.fapfile.reader import FapReader, read_fap
from protocol.fapfile.writer import write_fap
from protocol.frame import FapFrame
from server.errors import ServerError
from tests.support.faults import long_form

MB = 2**20
MASK3 = " ".join(["0", "0", "1", *["0"] * 65])
GOOD_FAP = f"2.1 hardening 25 2\n{MASK3}\n0 100\n{MASK3}\n1 200\n"


@contextmanager
def peak_memory(limit: int) -> Iterator[None]:
    """Fail when the traced allocation peak inside the block exceeds ``limit`` bytes."""
    tracemalloc.start()
    try:
        yield
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak <= limit, f"allocation peak {peak / MB:.1f} MB exceeds {limit / MB:.1f} MB"


def _garbage(seed: int, size: int) -> bytes:
    rng = random.Random(seed)
    return bytes(rng.randrange(256) for _ in range(size))


# --- .fap --------------------------------------------------------------------------------------
FAP_CASES: dict[str, tuple[str | bytes, int | None]] = {
    # name: (content, line the error must name; None = the file as a whole)
    "nan value": (GOOD_FAP.replace("200", "nan"), 5),
    "inf value": (GOOD_FAP.replace("200", "-Infinity"), 5),
    "value beyond float32": (GOOD_FAP.replace("200", "1" + "0" * 80), 5),
    "header nan fps": (GOOD_FAP.replace(" 25 2", " nan 2"), 1),
    "header inf fps": (GOOD_FAP.replace(" 25 2", " inf 2"), 1),
    "header zero fps": (GOOD_FAP.replace(" 25 2", " 0 2"), 1),
    "header count with 5000 digits": (GOOD_FAP.replace(" 25 2", " 25 " + "9" * 5000), 1),
    "header count negative": (GOOD_FAP.replace(" 25 2", " 25 -2"), 1),
    "mask of 10^6 ones": ("2.1 x 25 1\n" + " ".join(["1"] * 10**6) + "\n0 1\n", 2),
    "mask of 10^6 zeros": ("2.1 x 25 1\n" + " ".join(["0"] * 10**6) + "\n0 1\n", 2),
    "10^6 values on a line": (f"2.1 x 25 1\n{MASK3}\n0 " + " ".join(["7"] * 10**6) + "\n", 3),
    "mask token 2": (GOOD_FAP.replace(MASK3, MASK3.replace("1", "2"), 1), 2),
    "mask ends the file": (GOOD_FAP + MASK3 + "\n", 6),
    "value line too short": (GOOD_FAP.replace("1 200", "1"), 5),
    "extra value not on the last line": (GOOD_FAP.replace("0 100", "0 100 5"), 3),
    "frame number of 30 digits": (GOOD_FAP.replace("1 200", "1" * 30 + " 200"), 5),
    "NUL inside a value": (GOOD_FAP.replace("200", "2\x0000"), 5),
    "UTF-16 LE with BOM": (GOOD_FAP.encode("utf-16"), 1),
    "UTF-16 BE": (GOOD_FAP.encode("utf-16-be"), 1),
    "binary garbage 5 KB": (_garbage(1, 5000), None),
    "binary garbage 64 KB": (_garbage(2, 65536), None),
    "empty": ("", None),
    "viseme select out of range": (
        GOOD_FAP.replace(MASK3, "1" + MASK3[1:], 1).replace("0 100", "0 99 0 0 0 100"),
        3,
    ),
}


@pytest.mark.timeout(20)
@pytest.mark.parametrize("name", sorted(FAP_CASES))
def test_malformed_fap_gets_a_fap_file_error_naming_the_line(name: str) -> None:
    content, line = FAP_CASES[name]
    size = len(content)
    with peak_memory(max(8 * MB, 40 * size)), pytest.raises(ProtocolError) as info:
        read_fap(content, source=f"corpus/{name}.fap")
    err = info.value
    assert isinstance(err, FapFileError)
    assert err.source == f"corpus/{name}.fap"
    assert str(err).startswith(f"corpus/{name}.fap")
    if line is not None:
        assert err.line == line, str(err)
        assert f":{line}:" in str(err)


@pytest.mark.timeout(20)
def test_fap_header_claiming_10e12_frames_reads_what_is_there_in_constant_memory() -> None:
    """A count in the header is a claim, not an allocation: 2 frames, one FRAME_COUNT warning."""
    text = GOOD_FAP.replace(" 25 2", " 25 1000000000000")
    with peak_memory(2 * MB):
        fap = read_fap(text, "huge-count.fap")
    assert len(fap.frames) == 2
    assert fap.header.declared_frames == 10**12
    assert [w.code for w in fap.warnings] == ["frame_count"]
    with pytest.raises(FapFileError, match="frame_count"):
        read_fap(text, "huge-count.fap", strict=True)


@pytest.mark.timeout(60)
def test_every_truncation_of_a_valid_fap_reads_or_fails_cleanly() -> None:
    """Cut a real-looking file at every byte: a prefix of its frames, or a FapFileError."""
    frames = [
        FapFrame.from_mapping({3: float(10 * i), 19: float(-i), 48: 2000.0}, number=i)
        for i in range(6)
    ]
    text = write_fap(frames, 25.0, "trunc")
    outcomes = {"read": 0, "error": 0}
    sources: set[str] = set()
    for cut in range(len(text)):
        try:
            fap = read_fap(text[:cut], "cut.fap")
        except FapFileError as exc:
            sources.add(exc.source)
            outcomes["error"] += 1
            continue
        outcomes["read"] += 1
        assert len(fap.frames) <= len(frames)
        for got, want in zip(fap.frames, frames, strict=False):
            # a value cut short ("10" of "100") is still a number: only complete lines are equal
            assert got.mask.tolist() == want.mask.tolist()
    assert outcomes["error"] > 0, outcomes
    assert outcomes["read"] > 0, outcomes
    assert sources == {"cut.fap"}


@pytest.mark.timeout(20)
def test_fap_latin1_name_is_read_with_a_replacement_character() -> None:
    """A latin-1 byte in the header name is not UTF-8: replaced (U+FFFD), the frames are kept."""
    data = GOOD_FAP.replace("hardening", "caf\u00e9").encode("latin-1")
    fap = read_fap(data, "latin1.fap")
    assert fap.header.name == "caf\ufffd"
    assert len(fap.frames) == 2


@pytest.mark.timeout(20)
def test_fap_reader_over_a_strict_utf8_stream_of_latin1_bytes_raises_fap_file_error() -> None:
    data = GOOD_FAP.replace("0 100", "0 100").replace("hardening", "caf\u00e9").encode("latin-1")
    stream = io.TextIOWrapper(io.BytesIO(data), encoding="utf-8", newline="")
    with pytest.raises(FapFileError) as info:
        list(FapReader.from_stream(stream, "latin1.fap"))
    assert info.value.line == 1


@pytest.mark.timeout(20)
def test_small_binary_garbage_is_not_an_empty_fap_file() -> None:
    data = bytes([0x8F, 0x3C, 0xE1, 0x9A, 0x07, 0xFF, 0x6B, 0x30, 0xC4, 0x12])
    with pytest.raises(FapFileError):
        read_fap(data, "garbage.fap")


# --- FDP files -----------------------------------------------------------------------------------
def _json(**fields: Any) -> str:
    return json.dumps({"format": "facecast-fdp/1", **fields})


def _laughs(levels: int = 10, fan: int = 10) -> str:
    entities = ['<!ENTITY lol0 "lol">']
    for i in range(1, levels):
        entities.append(f'<!ENTITY lol{i} "{f"&lol{i - 1};" * fan}">')
    return (
        f'<?xml version="1.0"?><!DOCTYPE xfdp [{"".join(entities)}]>'
        f'<xfdp><fdp name="&lol{levels - 1};" index="1" affects="face"/></xfdp>'
    )


def _quadratic() -> str:
    blob = "A" * 3000
    return (
        f'<?xml version="1.0"?><!DOCTYPE xfdp [<!ENTITY a "{blob}">]>'
        f'<xfdp><fdp name="{"&a;" * 40000}" index="1" affects="face"/></xfdp>'
    )


FDP_CASES: dict[str, tuple[str, str | bytes, str]] = {
    # name: (file name, content, text the error must contain: the item or line)
    "json not an object": ("a.json", "[1, 2, 3]", "a.json"),
    "json wrong format id": ("a.json", '{"format": "facecast-fdp/2"}', "format"),
    "json syntax error on line 3": ("a.json", '{\n"format": "facecast-fdp/1",\n,}', "a.json:3"),
    "json points is a list": ("a.json", _json(points=[]), "points"),
    "json vertex is a string": ("a.json", _json(points={"2.1": {"vertex": "5"}}), "points.2.1"),
    "json vertex is a float": ("a.json", _json(points={"2.1": {"vertex": 5.5}}), "points.2.1"),
    "json vertex is a bool": ("a.json", _json(points={"2.1": {"vertex": True}}), "points.2.1"),
    "json NaN position": (
        "a.json",
        '{"format": "facecast-fdp/1", "points": {"2.1": {"position": [NaN, 0, 0]}}}',
        "points.2.1.position",
    ),
    "json Infinity fapu": (
        "a.json",
        '{"format": "facecast-fdp/1", "fapu0": {"MNS": Infinity}}',
        "fapu0.MNS",
    ),
    "json 1e999 fapu": (
        "a.json",
        '{"format": "facecast-fdp/1", "fapu0": {"MW": 1e999}}',
        "fapu0.MW",
    ),
    "json unknown feature point": ("a.json", _json(points={"99.1": {"vertex": 1}}), "99.1"),
    "json bad mask": ("a.json", _json(points={"2.1": {"vertex": 1, "mask": 3}}), "mask"),
    "json pivot of 2 numbers": ("a.json", _json(head_pivot=[1, 2]), "head_pivot"),
    "json viseme value a string": ("a.json", _json(visemes={"1": {"3": "x"}}), "visemes.1.3"),
    "json viseme id 99": ("a.json", _json(visemes={"99": {"3": 1}}), "visemes.99"),
    "json unknown field": ("a.json", _json(evil=1), "evil"),
    "json huge rigid list of strings": (
        "a.json",
        _json(rigid_parts=[{"name": "left_eye", "vertices": ["1"] * 200_000}]),
        "rigid_parts[0]",
    ),
    "utf-16 json": ("a.json", _json().encode("utf-16"), "a.json"),
    "binary garbage": ("a.fdp", _garbage(3, 4096), "a.fdp"),
    "empty file": ("a.json", "", "a.json"),
    "xml malformed": ("a.fdp", "<xfdp><fdp name='2.1'></xfdp>", "a.fdp:1"),
    "xml wrong root": ("a.fdp", "<notxfdp><!-- <xfdp --></notxfdp>", "<notxfdp>"),
    "xml billion laughs": ("a.fdp", _laughs(), "a.fdp"),
    "xml quadratic blowup": ("a.fdp", _quadratic(), "a.fdp"),
    "xml index not an integer": (
        "a.fdp",
        '<xfdp><fdp name="2.1" index="x" affects="face"/></xfdp>',
        "2.1",
    ),
    "xml influence fap out of range": (
        "a.fdp",
        '<xfdp><fdp name="2.1" index="1" affects="face"><influence fap="99"/></fdp></xfdp>',
        "2.1",
    ),
    "xml nan fapu": ("a.fdp", '<xfdp><head><fapu ES0="nan"/></head></xfdp>', "ES0"),
    "xml nan pivot": (
        "a.fdp",
        '<xfdp><entity alias="Rest"><bind item="LeftEye" submesh="e" pivotX="nan" '
        'pivotY="0" pivotZ="0"/></entity></xfdp>',
        "LeftEye",
    ),
    "greta no START": ("a_FDPs.txt", "GROUP 2 3\nEND\n", "#START"),
    "greta bad GROUP line": ("a_FDPs.txt", "#START\nGROUP two 3\nEND\n", "a_FDPs.txt:2"),
    "greta missing END": ("a_FDPs.txt", "#START\nGROUP 2 3\n", "END"),
    "greta two coordinates": (
        "a_FDPs.txt",
        "#START\nGROUP 2 3\nEND\n#GROUP 2\n1 2 #5\n",
        "a_FDPs.txt:5",
    ),
    "greta non-finite": (
        "a_FDPs.txt",
        "#START\nGROUP 2 3\nEND\n#GROUP 2\n1e999 2 3 #5\n",
        "a_FDPs.txt:5",
    ),
    "greta ref not a number": (
        "a_FDPs.txt",
        "#START\nGROUP 2 3\nEND\n#GROUP 2\n1 2 3 #x\n",
        "a_FDPs.txt:5",
    ),
    "greta undeclared group": (
        "a_FDPs.txt",
        "#START\nGROUP 2 3\nEND\n#GROUP 4\n1 2 3 #5\n",
        "a_FDPs.txt:4",
    ),
    "greta too many rows": (
        "a_FDPs.txt",
        "#START\nGROUP 2 1\nEND\n#GROUP 2\n1 2 3 #5\n1 2 3 #6\n",
        "a_FDPs.txt:6",
    ),
    "greta unknown point": (
        "a_FDPs.txt",
        "#START\nGROUP 99 1\nEND\n#GROUP 99\n1 2 3 #5\n",
        "a_FDPs.txt:5",
    ),
    "greta negative ref": (
        "a_FDPs.txt",
        "#START\nGROUP 2 1\nEND\n#GROUP 2\n1 2 3 #-7\n",
        "a_FDPs.txt:5",
    ),
}


@pytest.mark.timeout(20)
@pytest.mark.parametrize("name", sorted(FDP_CASES))
def test_malformed_fdp_gets_a_server_error_naming_the_item(tmp_path: Path, name: str) -> None:
    from server.core.fdp.formats import parse_fdp_file

    filename, content, where = FDP_CASES[name]
    path = tmp_path / filename
    path.write_bytes(content if isinstance(content, bytes) else content.encode("utf-8"))
    # expat stops entity amplification after its 8 MiB activation threshold: 32 MB is bound
    with peak_memory(max(32 * MB, 60 * len(content))), pytest.raises(ServerError) as info:
        parse_fdp_file(path)
    message = str(info.value)
    assert str(path) in message, message
    assert where in message, message


FDP_BUGS: dict[str, tuple[str, str, str]] = {
    "json nested 100000 deep": (
        "a.json",
        '{"format": "facecast-fdp/1", "comment": ' + "[" * 100_000 + "]" * 100_000 + "}",
        "BUG: parse_json catches only JSONDecodeError; deep nesting raises RecursionError "
        "(server/core/fdp/facecast_json.py, json.loads)",
    ),
    "xml indices not integers": (
        "a.fdp",
        '<xfdp><fdp name="2.1" index="3" affects="face"><indices>1 2 x</indices></fdp></xfdp>',
        "BUG: <indices> text is parsed with int() outside any try: ValueError escapes "
        "(server/core/fdp/xface.py, the `indices = [int(t) ...]` line)",
    ),
}


@pytest.mark.timeout(20)
@pytest.mark.parametrize(
    "name",
    sorted(FDP_BUGS),
)
def test_malformed_fdp_known_bugs(tmp_path: Path, name: str) -> None:
    from server.core.fdp.formats import parse_fdp_file

    filename, content, _ = FDP_BUGS[name]
    path = tmp_path / filename
    path.write_text(content, encoding="utf-8")
    with pytest.raises(ServerError) as info:
        parse_fdp_file(path)
    assert str(path) in str(info.value)


@pytest.mark.timeout(20)
def test_xml_external_entity_is_not_resolved(tmp_path: Path) -> None:
    """XXE: a SYSTEM entity must never pull a local file into the parsed FDP."""
    from server.core.fdp.formats import parse_fdp_file

    secret = tmp_path / "secret.txt"
    secret.write_text("hardening-secret-9f2c", encoding="utf-8")
    path = tmp_path / "xxe.fdp"
    path.write_text(
        f'<?xml version="1.0"?><!DOCTYPE xfdp [<!ENTITY e SYSTEM "{secret.as_uri()}">]>'
        '<xfdp><fdp name="2.1" index="1" affects="face"><indices>&e;</indices></fdp></xfdp>',
        encoding="utf-8",
    )
    try:
        raw = parse_fdp_file(path)
    except ServerError as exc:
        outcome = str(exc)
    else:
        outcome = repr(raw)
    assert "hardening-secret-9f2c" not in outcome


@pytest.fixture
def tetra_mesh() -> Any:
    from server.core.mesh import Mesh

    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    return Mesh(vertices, np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]]), source="t.obj")


@pytest.mark.timeout(20)
@pytest.mark.parametrize(
    ("content", "where"),
    [
        (_json(points={"2.1": {"vertex": 4}}), "points.2.1"),
        (_json(points={"2.1": {"vertex": -1}}), "points.2.1"),
        (_json(points={"2.1": {"vertex": 10**15}}), "points.2.1"),
        (_json(points={"2.1": {"vertex": 1}, "2.2": {"vertex": 1}}), "2.2"),
        (_json(rigid_parts=[{"name": "left_eye", "vertices": [0, 99]}]), "left_eye"),
        (_json(rigid_parts=[{"name": "left_eye", "vertices": list(range(10**6))}]), "left_eye"),
    ],
)
def test_fdp_out_of_range_for_the_mesh_names_the_item(
    tmp_path: Path, tetra_mesh: Any, content: str, where: str
) -> None:
    from server.core.fdp.model import load_fdp

    path = tmp_path / "a.json"
    path.write_text(content, encoding="utf-8")
    with peak_memory(max(32 * MB, 60 * len(content))), pytest.raises(ServerError) as info:
        load_fdp(path, tetra_mesh)
    assert str(path) in str(info.value)
    assert where in str(info.value), str(info.value)


# --- meshes --------------------------------------------------------------------------------------
OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\n"


def _trimesh() -> Any:
    import trimesh

    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    return trimesh.Trimesh(vertices=vertices, faces=np.array([[0, 1, 2], [0, 2, 3]]), process=False)


def _export(file_type: str, **kwargs: Any) -> bytes:
    data = _trimesh().export(file_type=file_type, **kwargs)
    return data if isinstance(data, bytes) else str(data).encode()


MeshMaker = Callable[[], bytes]

MESH_CASES: dict[str, tuple[str, MeshMaker, str]] = {
    # name: (file name, content maker, text the error must contain besides the file name)
    "obj truncated to a point cloud": ("a.obj", lambda: OBJ[:30].encode(), "triangle"),
    "obj nan vertex": ("a.obj", lambda: OBJ.replace("v 1 0 0", "v nan 0 0").encode(), "vertex 1"),
    "obj inf vertex": ("a.obj", lambda: OBJ.replace("v 1 0 0", "v 1 -inf 0").encode(), "vertex 1"),
    "obj face out of range": ("a.obj", lambda: (OBJ + "f 1 2 99\n").encode(), "line 7"),
    "obj negative face out of range": ("a.obj", lambda: (OBJ + "f -9 2 3\n").encode(), "line 7"),
    "obj binary garbage": ("a.obj", lambda: _garbage(4, 3000), "a.obj"),
    "obj empty": ("a.obj", lambda: b"", "a.obj"),
    "ply truncated": ("a.ply", lambda: _export("ply")[: len(_export("ply")) // 2], "PLY"),
    "ply declares 10^12 vertices": (
        "a.ply",
        lambda: _export("ply").replace(b"element vertex 4", b"element vertex 1000000000000"),
        "1,000,000,000,000 vertices is more than a face may have",
    ),
    "ply declares 10^12 faces": (
        "a.ply",
        lambda: _export("ply").replace(b"element face 2", b"element face 1000000000000"),
        "PLY",
    ),
    "ascii ply declares 10^12 vertices": (
        "a.ply",
        lambda: _export("ply", encoding="ascii").replace(
            b"element vertex 4", b"element vertex 1000000000000"
        ),
        "1,000,000,000,000 vertices is more than a face may have",
    ),
    "ascii ply face out of range": (
        "a.ply",
        lambda: _export("ply", encoding="ascii").replace(b"3 0 2 3", b"3 0 2 77"),
        "face 1",
    ),
    "ascii ply nan vertex": (
        "a.ply",
        lambda: _export("ply", encoding="ascii").replace(
            b"1.00000000 0.00000000 0.00000000", b"nan 0.00000000 0.00000000"
        ),
        "vertex 1",
    ),
    "ply header then zeros": (
        "a.ply",
        lambda: b"ply\nformat binary_little_endian 1.0\n" + bytes(500),
        "PLY",
    ),
    "glb truncated": ("a.glb", lambda: _export("glb")[: len(_export("glb")) // 2], "GLB"),
    "glb header claims 1 GB": (
        "a.glb",
        lambda: b"glTF" + struct.pack("<II", 2, 10**9) + bytes(200),
        "GLB",
    ),
    "gltf not json": ("a.gltf", lambda: b"{not json", "a.gltf"),
    "stl ascii cut mid-facet": (
        "a.stl",
        lambda: b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0\n",
        "a.stl",
    ),
    "unsupported suffix": ("a.blend", lambda: OBJ.encode(), "unsupported"),
}


@pytest.mark.timeout(20)
@pytest.mark.parametrize("name", sorted(MESH_CASES))
def test_malformed_mesh_gets_a_mesh_error_naming_file_and_item(tmp_path: Path, name: str) -> None:
    from server.core.mesh import load_mesh

    filename, make, where = MESH_CASES[name]
    content = make()
    path = tmp_path / filename
    path.write_bytes(content)
    with peak_memory(64 * MB), pytest.raises(ServerError) as info:
        load_mesh(path)
    message = str(info.value)
    assert str(path) in message, message
    assert where in message, message


@pytest.mark.timeout(20)
@pytest.mark.parametrize(
    "make",
    [
        pytest.param(lambda: _export("stl")[:100], id="stl truncated"),
        pytest.param(
            lambda: _export("stl")[:80] + struct.pack("<I", 2**31) + _export("stl")[84:],
            id="stl declares 2^31 triangles",
        ),
        pytest.param(lambda: _garbage(5, 3000), id="stl binary garbage"),
    ],
)
def test_malformed_stl_error_says_what_is_wrong(tmp_path: Path, make: MeshMaker) -> None:
    from server.core.mesh import load_mesh

    path = tmp_path / "a.stl"
    path.write_bytes(make())
    with peak_memory(64 * MB), pytest.raises(ServerError) as info:
        load_mesh(path)
    assert str(path) in str(info.value)
    assert "module" not in str(info.value).lower(), str(info.value)


@pytest.mark.timeout(20)
def test_obj_truncated_inside_the_last_face_line_is_refused(tmp_path: Path) -> None:
    from server.core.mesh import load_mesh

    path = tmp_path / "cut.obj"
    path.write_text(OBJ[:-3], encoding="utf-8")  # "... f 1 3 4\n" cut to "f 1 3"
    with pytest.raises(ServerError, match="line 6"):
        load_mesh(path)


# --- mutation fuzzing of valid files -------------------------------------------------------------
def _valid_files() -> dict[str, bytes]:
    from server.core.fdp.facecast_json import FORMAT_ID

    frames = [
        FapFrame.from_mapping({3: float(10 * i), 19: float(-i), 48: 2000.0}, number=i)
        for i in range(4)
    ]
    points = {
        "2.1": {"vertex": 0},
        "2.2": {"vertex": 1, "mask": "y"},
        "8.1": {"position": [0, 1, 0]},
    }
    return {
        "a.fap": write_fap(frames, 25.0, "mut").encode(),
        "a.json": json.dumps({"format": FORMAT_ID, "points": points}).encode(),
        "a.fdp": b'<xfdp><head><fapu ES0="1.5" MNS0="0.7"/></head><fdp name="2.1" index="1" '
        b'affects="face"><indices>1 2 3</indices><influence fap="2" weight="0.5"/></fdp></xfdp>',
        "a_FDPs.txt": b"#START\nGROUP 2 2\nEND\n#GROUP 2\n0.1 0.2 0.3 #1\n0.4 0.5 0.6 #2\n",
        "a.obj": OBJ.encode(),
    }


def _load(path: Path) -> None:
    from server.core.fdp.formats import parse_fdp_file
    from server.core.mesh import load_mesh

    if path.suffix == ".fap":
        read_fap(path.read_bytes(), str(path))
    elif path.suffix == ".obj":
        load_mesh(path)
    else:
        parse_fdp_file(path)


def _mutation_run(tmp_path: Path, iterations: int) -> dict[str, int]:
    from tests.support.fuzzing import mutate_bytes

    rng = random.Random(20261213)
    outcomes = {"read": 0, "refused": 0}
    escaped: list[str] = []
    for name, data in _valid_files().items():
        path = tmp_path / name
        for _ in range(iterations):
            mutated = data
            for _ in range(rng.randint(1, 4)):
                mutated = mutate_bytes(rng, mutated)
            path.write_bytes(mutated)
            try:
                _load(path)
            except (ProtocolError, ServerError) as exc:
                outcomes["refused"] += 1
                if str(path) not in str(exc) and len(escaped) < 10:
                    escaped.append(f"{name}: error does not name the file: {exc}")
                continue
            except Exception as exc:  # anything else escaping is the bug this test looks for
                if len(escaped) < 10:
                    escaped.append(f"{name}: {type(exc).__name__}: {exc} for {mutated[:120]!r}")
                continue
            outcomes["read"] += 1
    assert not escaped, "\n".join(escaped)
    return outcomes


@pytest.mark.timeout(60)
@pytest.mark.filterwarnings("ignore")
def test_mutated_valid_files_read_or_fail_cleanly(tmp_path: Path) -> None:
    """200 random byte mutations of each valid file kind: read, or the root error naming it."""
    with peak_memory(64 * MB):
        outcomes = _mutation_run(tmp_path, 200)
    print(f"\nfile mutations: {outcomes}")
    assert outcomes["refused"] > 0


@long_form
@pytest.mark.slow
@pytest.mark.timeout(1800)
@pytest.mark.filterwarnings("ignore")
def test_mutated_valid_files_long_form(tmp_path: Path) -> None:
    outcomes = _mutation_run(tmp_path, 5_000)
    print(f"\nfile mutations (long): {outcomes}")
