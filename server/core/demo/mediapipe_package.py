"""Where the demo face's geometry comes from: MediaPipe's ``@mediapipe/face_mesh`` npm package.

facecast ships the canonical face as package data (``data/canonical_face.npz``, see
:mod:`server.core.demo.face`). This module decodes the same mesh from the npm package, which
is how that file was made and how a test keeps the two identical.

The package's ``face_mesh_solution_packed_assets.data`` is an Emscripten file bundle; the loader
script beside it lists every entry's byte range. The entry
``geometry_pipeline_metadata_landmarks.binarypb`` is a ``GeometryPipelineMetadata`` protobuf
whose field 1 ``canonical_mesh`` is a ``Mesh3d``: ``vertex_buffer`` (field 3, packed float, 5
per vertex: x y z u v) and ``index_buffer`` (field 4, packed uint32, 3 per triangle). It is
decoded by hand (a few varints), so nothing needs a protobuf runtime.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from server.core.demo.face import CANONICAL_FACE_COUNT, CANONICAL_VERTEX_COUNT
from server.core.mesh import Mesh
from server.errors import MeshError

#: Where the npm package lives under the web client directory.
PACKAGE_SUBDIR = Path("node_modules") / "@mediapipe" / "face_mesh"
DATA_FILE = "face_mesh_solution_packed_assets.data"
LOADER_FILE = "face_mesh_solution_packed_assets_loader.js"
ENTRY_NAME = "geometry_pipeline_metadata_landmarks.binarypb"


def find_entry(loader_js: str, name: str = ENTRY_NAME) -> tuple[int, int]:
    """(start, end) byte range of the bundle entry whose file name ends with ``name``.

    Parses the ``loadPackage({"files": [...]})`` metadata of the Emscripten loader script.
    """
    m = re.search(r"loadPackage\((\{.*?\})\);", loader_js, flags=re.DOTALL)
    if not m:
        raise MeshError(f"demo face: no loadPackage({{...}}) metadata in {LOADER_FILE}")
    try:
        meta = json.loads(m.group(1))
        files = meta["files"]
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise MeshError(f"demo face: unreadable loadPackage metadata in {LOADER_FILE}") from exc
    hits = [f for f in files if str(f.get("filename", "")).endswith("/" + name)]
    if len(hits) != 1:
        raise MeshError(f"demo face: {LOADER_FILE} lists {len(hits)} entries named {name}")
    start, end = int(hits[0]["start"]), int(hits[0]["end"])
    size = meta.get("remote_package_size")
    if not 0 <= start < end or (isinstance(size, int) and end > size):
        raise MeshError(f"demo face: bad byte range {start}..{end} for {name} in {LOADER_FILE}")
    return start, end


# -- protobuf wire format (just what Mesh3d needs) ----------------------------------------------


def _varint(buf: bytes, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if pos >= len(buf):
            raise MeshError("demo face: truncated varint in the canonical mesh protobuf")
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise MeshError("demo face: varint too long in the canonical mesh protobuf")


def _fields(buf: bytes) -> list[tuple[int, int, bytes | int]]:
    """Top-level (field number, wire type, payload) triples of a protobuf message."""
    out: list[tuple[int, int, bytes | int]] = []
    pos = 0
    while pos < len(buf):
        key, pos = _varint(buf, pos)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _varint(buf, pos)
            out.append((number, wire, value))
        elif wire == 1:
            out.append((number, wire, buf[pos : pos + 8]))
            pos += 8
        elif wire == 2:
            length, pos = _varint(buf, pos)
            if pos + length > len(buf):
                raise MeshError(f"demo face: field {number} overruns the protobuf message")
            out.append((number, wire, buf[pos : pos + length]))
            pos += length
        elif wire == 5:
            out.append((number, wire, buf[pos : pos + 4]))
            pos += 4
        else:
            raise MeshError(f"demo face: unsupported protobuf wire type {wire} (field {number})")
    return out


def decode_canonical_mesh(
    blob: bytes,
) -> tuple[NDArray[np.float64], NDArray[np.float32], NDArray[np.int64]]:
    """Decode ``GeometryPipelineMetadata.canonical_mesh``: (V,3) xyz cm, (V,2) uv, (F,3) faces."""
    meshes = [p for n, w, p in _fields(blob) if n == 1 and w == 2]
    if len(meshes) != 1 or not isinstance(meshes[0], bytes):
        raise MeshError("demo face: expected one canonical_mesh (field 1) in the metadata")
    floats: list[bytes] = []
    indices: list[NDArray[np.uint32]] = []
    for number, wire, payload in _fields(meshes[0]):
        if number == 3 and wire == 2 and isinstance(payload, bytes):
            floats.append(payload)  # packed repeated float
        elif number == 3 and wire == 5 and isinstance(payload, bytes):
            floats.append(payload)  # unpacked float
        elif number == 4 and wire == 2 and isinstance(payload, bytes):
            # packed repeated uint32: varints
            vals: list[int] = []
            pos = 0
            while pos < len(payload):
                value, pos = _varint(payload, pos)
                vals.append(value)
            indices.append(np.asarray(vals, dtype=np.uint32))
        elif number == 4 and wire == 0 and isinstance(payload, int):
            indices.append(np.asarray([payload], dtype=np.uint32))
    vb = np.frombuffer(b"".join(floats), dtype="<f4")
    ib = np.concatenate(indices) if indices else np.zeros(0, dtype=np.uint32)
    if vb.size == 0 or vb.size % 5 or ib.size == 0 or ib.size % 3:
        raise MeshError(
            f"demo face: canonical mesh has {vb.size} floats (want 5 per vertex) and "
            f"{ib.size} indices (want 3 per triangle)"
        )
    table = vb.reshape(-1, 5)
    return (
        table[:, :3].astype(np.float64),
        table[:, 3:5].astype(np.float32),
        ib.reshape(-1, 3).astype(np.int64),
    )


def mesh_from_package(pkg: Path) -> Mesh:
    """The canonical face decoded from an installed ``@mediapipe/face_mesh`` folder ``pkg``
    (468 vertices, 898 faces, closed), exactly as MediaPipe ships it."""
    data_path, loader_path = pkg / DATA_FILE, pkg / LOADER_FILE
    for p in (loader_path, data_path):
        if not p.is_file():
            raise MeshError(f"{p} not found: is {pkg} an installed @mediapipe/face_mesh?")
    start, end = find_entry(loader_path.read_text(encoding="utf-8"))
    with data_path.open("rb") as fh:
        fh.seek(start)
        blob = fh.read(end - start)
    if len(blob) != end - start:
        raise MeshError(f"demo face: {data_path} is shorter than its loader says ({end} bytes)")
    vertices, uvs, faces = decode_canonical_mesh(blob)
    if vertices.shape[0] != CANONICAL_VERTEX_COUNT or faces.shape[0] != CANONICAL_FACE_COUNT:
        raise MeshError(
            f"demo face: decoded {vertices.shape[0]} vertices / {faces.shape[0]} faces, expected "
            f"{CANONICAL_VERTEX_COUNT} / {CANONICAL_FACE_COUNT}: unexpected @mediapipe/face_mesh "
            "version"
        )
    return Mesh(
        vertices=vertices, faces=faces, uvs=uvs, submeshes={}, source=f"{data_path}#{ENTRY_NAME}"
    )
