"""The neutral mesh a viewer's deltas apply to, fetched from the server over HTTP.

``GET /api/meshes/{id}/geometry`` answers one msgpack map with ``positions`` (V×3 little-endian
float32 bytes) and ``indices`` (F×3 little-endian uint32 bytes); JSON, nested or flat lists and
the key names ``vertices`` / ``triangles`` / ``faces`` are read too. A textured face also has
``corner_uvs`` (F×3×2 float32) and ``texture``, whose image is ``GET /api/meshes/{id}/texture``
(PROTOCOL.md §3.4.1). Everything is checked before use: a viewer never indexes outside the
vertices it was given.
"""

from __future__ import annotations

import json
import urllib.error
import urllib.request
from dataclasses import dataclass, replace
from typing import Any, Final
from urllib.parse import quote

import msgpack
import numpy as np
from numpy.typing import NDArray

from client.endpoints import LOOPBACK_OPENER, unreachable
from client.errors import ConnectError

GEOMETRY_TIMEOUT: Final = 30.0
"""Seconds allowed for the geometry download."""

MAX_GEOMETRY_BYTES: Final = 512 * 1024 * 1024
"""Largest geometry document read (a 10-million-vertex mesh is ~240 MB of positions)."""

MAX_TEXTURE_BYTES: Final = 256 * 1024 * 1024
"""Largest texture image read (the server refuses images over 8192² pixels)."""


@dataclass(frozen=True, slots=True)
class Geometry:
    """The neutral mesh a session's deltas apply to.

    Attributes:
        mesh: mesh id.
        vertices: (V, 3) float32 neutral positions, mesh units.
        triangles: (F, 3) int32 vertex indices.
        corner_uvs: (F, 3, 2) float32 UV of each triangle corner (seams kept), or None.
        texture: (H, W, 3) uint8 RGB base-colour image, row 0 at the top, or None.
    """

    mesh: str
    vertices: NDArray[np.float32]
    triangles: NDArray[np.int32]
    corner_uvs: NDArray[np.float32] | None = None
    texture: NDArray[np.uint8] | None = None


def _array(value: Any, dtype: str, width: int, what: str) -> NDArray[Any]:
    """A (N, width) array from little-endian binary, a nested list or a flat list."""
    try:
        if isinstance(value, bytes | bytearray | memoryview):
            if len(value) % (np.dtype(dtype).itemsize * width):
                raise ValueError(f"{len(value)} bytes is not a whole number of rows")
            array = np.frombuffer(value, dtype=dtype)
        else:
            array = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ConnectError(f"geometry {what} is not numeric: {exc}") from exc
    if array.ndim == 1 and array.size % width == 0:
        array = array.reshape(-1, width)
    if array.ndim != 2 or array.shape[1] != width:
        raise ConnectError(f"geometry {what} must be (N, {width}), got {array.shape}")
    return np.ascontiguousarray(array)


def parse_geometry(mesh: str, document: Any) -> Geometry:
    """A :class:`Geometry` from the decoded ``GET /api/meshes/{id}/geometry`` document.

    The server sends one msgpack map with ``positions`` (V×3 little-endian float32 bytes) and
    ``indices`` (F×3 little-endian uint32 bytes); nested or flat lists (JSON) are accepted too,
    as are the key names ``vertices`` and ``triangles``/``faces``.
    """
    if not isinstance(document, dict):
        raise ConnectError(f"geometry of {mesh!r} is not a map")
    verts = next((document[k] for k in ("positions", "vertices") if k in document), None)
    tris = next((document[k] for k in ("indices", "triangles", "faces") if k in document), None)
    if verts is None or tris is None:
        keys = sorted(map(str, document))
        raise ConnectError(f"geometry of {mesh!r} lacks positions/indices (keys: {keys})")
    vertices = _array(verts, "<f4", 3, "positions").astype(np.float32)
    triangles = _array(tris, "<u4" if isinstance(tris, bytes) else "<i8", 3, "indices")
    if not np.isfinite(vertices).all():
        raise ConnectError(f"geometry of {mesh!r} has non-finite vertices")
    if len(triangles) and (triangles.min() < 0 or triangles.max() >= len(vertices)):
        raise ConnectError(f"geometry of {mesh!r} has triangle indices outside 0..V-1")
    corners = None
    if document.get("corner_uvs") is not None:
        flat = _array(document["corner_uvs"], "<f4", 2, "corner_uvs")
        if len(flat) != 3 * len(triangles) or not np.isfinite(flat).all():
            raise ConnectError(
                f"geometry of {mesh!r} has {len(flat)} finite corner UVs for "
                f"{3 * len(triangles)} triangle corners"
            )
        corners = flat.reshape(-1, 3, 2).astype(np.float32)
    return Geometry(mesh, vertices, triangles.astype(np.int32), corners)


def decode_texture(mesh: str, data: bytes) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 RGB of the encoded image ``GET …/texture`` answered (Pillow)."""
    import io

    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as image:
            return np.asarray(image.convert("RGB"), dtype=np.uint8)
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise ConnectError(f"texture of {mesh!r} is not an image Pillow can read ({exc})") from exc


def _get(url: str, accept: str, token: str | None, limit: int) -> tuple[bytes, str]:
    """(body, content type) of a GET, or :class:`ConnectError` naming the URL."""
    request = urllib.request.Request(url, headers={"Accept": accept})
    if token:
        request.add_header("Authorization", f"Bearer {token}")
    try:
        with LOOPBACK_OPENER.open(request, timeout=GEOMETRY_TIMEOUT) as response:
            body = response.read(limit + 1)
            content_type = response.headers.get("Content-Type", "")
    except urllib.error.HTTPError as exc:
        raise ConnectError(f"GET {url}: HTTP {exc.code} {exc.reason}") from exc
    except (urllib.error.URLError, OSError) as exc:
        raise ConnectError(f"GET {url}: {unreachable(url, exc)}") from exc
    if len(body) > limit:
        raise ConnectError(f"GET {url}: larger than {limit} bytes")
    return body, content_type


def fetch_geometry_sync(base: str, mesh: str, token: str | None = None) -> Geometry:
    """Blocking GET of a mesh's neutral geometry, and of its texture when it has one (run it in
    a thread from async code)."""
    url = f"{base}/api/meshes/{quote(mesh, safe='')}/geometry"
    body, content_type = _get(
        url, "application/msgpack, application/json", token, MAX_GEOMETRY_BYTES
    )
    try:
        if "json" in content_type:
            document = json.loads(body)
        else:
            document = msgpack.unpackb(body, raw=False, strict_map_key=False)
    except ValueError as exc:
        raise ConnectError(f"GET {url}: unreadable {content_type or 'body'} ({exc})") from exc
    geometry = parse_geometry(mesh, document)
    if not isinstance(document.get("texture"), dict) or geometry.corner_uvs is None:
        return geometry
    image, _ = _get(f"{url[: -len('geometry')]}texture", "image/*", token, MAX_TEXTURE_BYTES)
    return replace(geometry, texture=decode_texture(mesh, image))
