"""A face's texture: the base-colour image of its material, and UVs per triangle corner.

OBJ files give UVs per face corner (``f v/vt``), so a vertex on a UV seam has two UVs; glTF
splits such vertices in the file. A :class:`~server.core.mesh.Mesh` keeps its vertices as the
file has them (FDP files name them by index) and carries the UVs per corner,
``corner_uvs`` (F, 3, 2): a renderer splits vertices where it must, and the face still moves
as one (docs/FDP.md, "Meshes"). The image is kept encoded (PNG or JPEG bytes, as the file had
it) so that the server can send it as is; :meth:`Texture.pixels` decodes it.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from server.errors import MeshError

MAX_TEXTURE_PIXELS = 8192 * 8192
"""Larger images are refused: a 16k texture is a gigabyte decoded."""


@dataclass(frozen=True)
class Texture:
    """An encoded image (``data``: PNG or JPEG bytes, ``media_type``) and its size in pixels."""

    data: bytes
    media_type: str
    width: int
    height: int

    def pixels(self) -> NDArray[np.uint8]:
        """(height, width, 3) uint8 RGB, row 0 at the top."""
        from PIL import Image

        with Image.open(io.BytesIO(self.data)) as image:
            return np.asarray(image.convert("RGB"), dtype=np.uint8)


def texture_from_image(image: Any, src: str) -> Texture | None:
    """A :class:`Texture` of a PIL image (re-encoded as PNG unless it came as PNG/JPEG)."""
    if image is None:
        return None
    width, height = image.size
    if width * height > MAX_TEXTURE_PIXELS:
        raise MeshError(f"{src}: texture of {width}x{height} pixels is too large; scale it down")
    fmt = (getattr(image, "format", None) or "").upper()
    buffer = io.BytesIO()
    if fmt == "JPEG":
        image.save(buffer, format="JPEG", quality=92)
        return Texture(buffer.getvalue(), "image/jpeg", width, height)
    image.save(buffer, format="PNG")
    return Texture(buffer.getvalue(), "image/png", width, height)


def material_texture(geom: Any, src: str) -> Texture | None:
    """The base-colour texture of a trimesh geometry's material, if it has one."""
    material = getattr(getattr(geom, "visual", None), "material", None)
    if material is None:
        return None
    image = getattr(material, "image", None) or getattr(material, "baseColorTexture", None)
    if image is not None and getattr(image, "format", None) is None and image.size == (2, 2):
        # trimesh's stand-in when an OBJ has UVs but its .mtl or image is missing
        # (trimesh.visual.material.empty_material): four pixels of one colour, read from no file.
        return None
    return texture_from_image(image, src)


def obj_corner_uvs(path: Path, face_count: int) -> NDArray[np.float32] | None:
    """(F, 3, 2) float32 UVs per corner from an OBJ's ``vt`` and ``f v/vt`` lines, polygons
    fanned as trimesh fans them; None when the file has no UVs or the count does not match."""
    uvs: list[tuple[float, float]] = []
    corners: list[tuple[int, int, int]] = []
    try:
        with path.open(encoding="utf-8", errors="replace") as fh:
            for line in fh:
                if line.startswith("vt "):
                    parts = line.split()
                    uvs.append((float(parts[1]), float(parts[2]) if len(parts) > 2 else 0.0))
                elif line.startswith("f "):
                    refs = [_vt_ref(token, len(uvs)) for token in line.split()[1:]]
                    if any(r is None for r in refs):
                        return None
                    idx = [r for r in refs if r is not None]
                    corners.extend((idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1))
    except (OSError, ValueError):
        return None
    if not uvs or len(corners) != face_count:
        return None
    table = np.asarray(uvs, dtype=np.float32)
    index = np.asarray(corners, dtype=np.int64)
    if index.min() < 0 or index.max() >= len(table):
        return None
    return np.ascontiguousarray(table[index])


def _vt_ref(token: str, count: int) -> int | None:
    parts = token.split("/")
    if len(parts) < 2 or not parts[1]:
        return None
    ref = int(parts[1])
    return ref - 1 if ref > 0 else count + ref


def write_material(texture: Texture, mtl_path: Path) -> list[Path]:
    """Write ``texture``'s image beside ``mtl_path`` (same stem, ``.png`` or ``.jpg``, the bytes
    as they are) and a material library naming it as material ``skin``; both paths."""
    image = mtl_path.with_suffix(".jpg" if texture.media_type == "image/jpeg" else ".png")
    image.write_bytes(texture.data)
    mtl_path.write_text(
        f"# written by facecast\nnewmtl skin\nKa 1 1 1\nKd 1 1 1\nmap_Kd {image.name}\n",
        encoding="utf-8",
    )
    return [mtl_path, image]
