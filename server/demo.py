"""The embedded demo face: MediaPipe's canonical face mesh, with the mouth and eyes opened.

The mesh is not shipped with facecast: it is decoded from the ``@mediapipe/face_mesh`` npm
package the web client installs anyway (``make install``). The package's
``face_mesh_solution_packed_assets.data`` is an Emscripten file bundle; the loader script beside
it lists every entry's byte range. The entry ``geometry_pipeline_metadata_landmarks.binarypb`` is
a ``GeometryPipelineMetadata`` protobuf whose field 1 ``canonical_mesh`` is a ``Mesh3d``:
``vertex_buffer`` (field 3, packed float, 5 per vertex: x y z u v) and ``index_buffer``
(field 4, packed uint32, 3 per triangle). It is decoded by hand (a few varints) so the server
needs no protobuf runtime.

The canonical mesh closes the mouth and the eyes with 46 triangles spanning the inner lip
contour and the two eye contours. :func:`demo_mesh` removes exactly the faces whose three
corners all lie on one of those rings (:data:`INNER_LIP_RING`, :data:`LEFT_EYE_RING`,
:data:`RIGHT_EYE_RING`), leaving 852 faces and 4 boundary loops (face oval, mouth, two eyes).

Units are cm; vertex i is MediaPipe Face Mesh landmark i; +x is the face's own left.
"""

from __future__ import annotations

import json
import os
import re
from importlib import resources
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .errors import MeshError
from .fdp import Fdp, resolve_fdp
from .fdp_formats import parse_json
from .mesh import Mesh

#: Where the npm package lives under the web client directory.
PACKAGE_SUBDIR = Path("node_modules") / "@mediapipe" / "face_mesh"
DATA_FILE = "face_mesh_solution_packed_assets.data"
LOADER_FILE = "face_mesh_solution_packed_assets_loader.js"
ENTRY_NAME = "geometry_pipeline_metadata_landmarks.binarypb"
WEB_DIR_ENV = "FACECAST_WEB_DIR"

CANONICAL_VERTEX_COUNT = 468
CANONICAL_FACE_COUNT = 898

# Closed contours of the canonical mesh, in walking order (MediaPipe face_mesh_connections:
# the inner half of FACEMESH_LIPS, FACEMESH_LEFT_EYE, FACEMESH_RIGHT_EYE). Left = +x.
INNER_LIP_RING: tuple[int, ...] = (
    78, 191, 80, 81, 82, 13, 312, 311, 310, 415,
    308, 324, 318, 402, 317, 14, 87, 178, 88, 95,
)  # fmt: skip
LEFT_EYE_RING: tuple[int, ...] = (
    362, 398, 384, 385, 386, 387, 388, 466, 263, 249, 390, 373, 374, 380, 381, 382,
)  # fmt: skip
RIGHT_EYE_RING: tuple[int, ...] = (
    133, 173, 157, 158, 159, 160, 161, 246, 33, 7, 163, 144, 145, 153, 154, 155,
)  # fmt: skip

DEMO_FDP_RESOURCE = "demo_face.fdp.json"


def web_dir() -> Path:
    """The web client directory: ``$FACECAST_WEB_DIR``, else ``<repo>/client/web``."""
    env = os.environ.get(WEB_DIR_ENV)
    if env:
        return Path(env)
    return Path(__file__).resolve().parent.parent / "client" / "web"


def package_dir() -> Path:
    return web_dir() / PACKAGE_SUBDIR


def _missing(what: Path) -> MeshError:
    return MeshError(
        f"demo face: {what} not found. The demo face is decoded from the @mediapipe/face_mesh "
        f"npm package: run `make install` (or `npm ci` in client/web), or set {WEB_DIR_ENV} to "
        "the directory that holds node_modules/"
    )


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


def canonical_mesh(directory: Path | None = None) -> Mesh:
    """The canonical face exactly as MediaPipe ships it (468 vertices, 898 faces, closed)."""
    pkg = directory if directory is not None else package_dir()
    data_path, loader_path = pkg / DATA_FILE, pkg / LOADER_FILE
    for p in (loader_path, data_path):
        if not p.is_file():
            raise _missing(p)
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


def aperture_rings() -> list[NDArray[np.int64]]:
    """The inner lip ring and the left and right eye rings, (N,) int64 each."""
    return [np.asarray(r, dtype=np.int64) for r in (INNER_LIP_RING, LEFT_EYE_RING, RIGHT_EYE_RING)]


def demo_mesh(directory: Path | None = None) -> Mesh:
    """The demo face: canonical face with mouth and eyes open (468 vertices, 852 faces, cm)."""
    closed = canonical_mesh(directory)
    opened = closed.open_apertures(list(aperture_rings()))
    opened.source = "demo face (MediaPipe canonical face, mouth and eyes opened)"
    return opened


def demo_fdp_text() -> str:
    """The shipped demo FDP (``server/data/demo_face.fdp.json``) as text."""
    return resources.files("server").joinpath("data", DEMO_FDP_RESOURCE).read_text(encoding="utf-8")


def demo_fdp(mesh: Mesh) -> Fdp:
    """The verified feature points of the demo face (see docs/FDP.md for the checks)."""
    raw = parse_json(demo_fdp_text(), f"server/data/{DEMO_FDP_RESOURCE}")
    return resolve_fdp(raw, mesh, strict=True)
