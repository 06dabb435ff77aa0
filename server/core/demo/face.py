"""The built-in demo face: MediaPipe's canonical face mesh, with the mouth and eyes opened.

The geometry ships with facecast as package data: ``data/canonical_face.npz`` holds MediaPipe's
canonical face exactly as the ``@mediapipe/face_mesh`` npm package carries it (Apache-2.0; see
``data/NOTICE``, and :mod:`server.core.demo.mediapipe_package` for how it is decoded), so
:func:`demo_mesh` needs no npm, no checkout and no environment variable.

The canonical mesh closes the mouth and the eyes with 46 triangles spanning the inner lip
contour and the two eye contours. :func:`demo_mesh` removes exactly the faces whose three
corners all lie on one of those rings (:data:`INNER_LIP_RING`, :data:`LEFT_EYE_RING`,
:data:`RIGHT_EYE_RING`), leaving 852 faces and 4 boundary loops (face oval, mouth, two eyes).

Units are cm; vertex i is MediaPipe Face Mesh landmark i; +x is the face's own left.
"""

from __future__ import annotations

import io
from importlib import resources

import numpy as np
from numpy.typing import NDArray

from server.core.fdp.facecast_json import parse_json
from server.core.fdp.model import Fdp, resolve_fdp
from server.core.mesh import Mesh
from server.errors import MeshError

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
CANONICAL_RESOURCE = "canonical_face.npz"
_DATA = "server.core.demo"


def canonical_mesh_arrays(
    blob: bytes,
) -> tuple[NDArray[np.float64], NDArray[np.float32], NDArray[np.int64]]:
    """The shipped archive's arrays: (V, 3) float64 xyz cm, (V, 2) float32 uv, (F, 3) faces."""
    with np.load(io.BytesIO(blob), allow_pickle=False) as archive:
        table = np.asarray(archive["vertices"], dtype="<f4")
        faces = np.asarray(archive["faces"], dtype=np.int64)
    if table.shape != (CANONICAL_VERTEX_COUNT, 5) or faces.shape != (CANONICAL_FACE_COUNT, 3):
        raise MeshError(
            f"demo face: {CANONICAL_RESOURCE} holds {table.shape} vertices and {faces.shape} "
            "faces: the installed package is damaged; reinstall facecast"
        )
    return table[:, :3].astype(np.float64), table[:, 3:5].astype(np.float32), faces


def canonical_mesh() -> Mesh:
    """The canonical face exactly as MediaPipe ships it (468 vertices, 898 faces, closed)."""
    blob = resources.files(_DATA).joinpath("data", CANONICAL_RESOURCE).read_bytes()
    vertices, uvs, faces = canonical_mesh_arrays(blob)
    return Mesh(
        vertices=vertices,
        faces=faces,
        uvs=uvs,
        submeshes={},
        source=f"MediaPipe canonical face ({CANONICAL_RESOURCE})",
    )


def aperture_rings() -> list[NDArray[np.int64]]:
    """The inner lip ring and the left and right eye rings, (N,) int64 each."""
    return [np.asarray(r, dtype=np.int64) for r in (INNER_LIP_RING, LEFT_EYE_RING, RIGHT_EYE_RING)]


def demo_mesh() -> Mesh:
    """The demo face: canonical face with mouth and eyes open (468 vertices, 852 faces, cm)."""
    opened = canonical_mesh().open_apertures(list(aperture_rings()))
    opened.source = "demo face (MediaPipe canonical face, mouth and eyes opened)"
    return opened


def demo_fdp_text() -> str:
    """The shipped demo FDP (``server/core/demo/data/demo_face.fdp.json``) as text."""
    return resources.files(_DATA).joinpath("data", DEMO_FDP_RESOURCE).read_text(encoding="utf-8")


def demo_fdp(mesh: Mesh) -> Fdp:
    """The verified feature points of the demo face (see docs/FDP.md for the checks)."""
    raw = parse_json(demo_fdp_text(), f"server/core/demo/data/{DEMO_FDP_RESOURCE}")
    return resolve_fdp(raw, mesh, strict=True)
