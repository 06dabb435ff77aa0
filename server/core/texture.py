"""A face's texture: the base-colour image of its material, and UVs per triangle corner.

OBJ files give UVs per face corner (``f v/vt``), so a vertex on a UV seam has two UVs; glTF
splits such vertices in the file. A :class:`~server.core.mesh.Mesh` keeps its vertices as the
file has them (FDP files name them by index) and carries the UVs per corner,
``corner_uvs`` (F, 3, 2): a renderer splits vertices where it must, and the face still moves
as one (docs/FDP.md, "Meshes"). The image is kept encoded (PNG or JPEG bytes, as the file had
it: an OBJ's image file is kept byte for byte, a glTF's decoded image is re-encoded) so that the
server can send it as is; :meth:`Texture.pixels` decodes it.
"""

from __future__ import annotations

import io
import re
from dataclasses import dataclass
from pathlib import Path, PureWindowsPath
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
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return None
    uv_rows = re.findall(r"^vt[ \t]+(\S+)(?:[ \t]+(\S+))?", text, re.MULTILINE)
    face_lines = re.findall(r"^f[ \t]+(.*\S)", text, re.MULTILINE)
    if not uv_rows or not face_lines:
        return None
    try:
        table = _uv_table(uv_rows)
        refs = _corner_refs(face_lines, len(table), text)
    except ValueError:
        return None
    if refs is None:
        return None
    counts, flat = refs
    index = _fanned(counts, flat)
    if len(index) != face_count or index.min() < 0 or index.max() >= len(table):
        return None
    return np.ascontiguousarray(table[index])


def _uv_table(rows: list[tuple[str, str]]) -> NDArray[np.float32]:
    """(N, 2) float32 of the ``vt`` lines' (u, v) texts (a missing v is 0)."""
    if all(v for _, v in rows):
        return np.array(rows, dtype=np.float64).astype(np.float32)
    return np.array([(float(u), float(v or 0.0)) for u, v in rows], dtype=np.float32)


def _corner_refs(
    face_lines: list[str], uv_count: int, text: str
) -> tuple[NDArray[np.int64], NDArray[np.int64]] | None:
    """(faces,) corner counts and (corners,) 0-based ``vt`` indices of every face line, or None
    when a corner has no ``vt``. Negative (relative) references count back from the ``vt``
    lines above their face, as OBJ defines them."""
    counts = np.fromiter((len(line.split()) for line in face_lines), dtype=np.int64)
    tokens = re.findall(r"(?:^|\s)[^/\s]+/([^/\s]*)", "\n".join(face_lines))
    if len(tokens) != int(counts.sum()) or not all(tokens):
        return None
    flat = np.array(tokens, dtype=np.int64)
    if (flat < 0).any():
        return _relative_refs(text, counts, flat)
    return counts, flat - 1


def _relative_refs(
    text: str, counts: NDArray[np.int64], flat: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Negative ``vt`` references resolved against the number of ``vt`` lines before each face."""
    seen: list[int] = []
    uvs = 0
    for line in text.splitlines():
        if line.startswith("vt ") or line.startswith("vt\t"):
            uvs += 1
        elif line.startswith("f ") or line.startswith("f\t"):
            seen.append(uvs)
    before = np.repeat(np.asarray(seen, dtype=np.int64), counts)
    return counts, np.where(flat > 0, flat - 1, before + flat)


def _fanned(counts: NDArray[np.int64], flat: NDArray[np.int64]) -> NDArray[np.int64]:
    """(T, 3) triangle corners of polygons with ``counts`` corners each, fanned from their
    first corner: (0, k, k + 1) for k = 1 .. n - 2."""
    if (counts == 3).all():
        return flat.reshape(-1, 3)
    starts = np.cumsum(counts) - counts
    per = np.maximum(counts - 2, 0)
    first = np.repeat(starts, per)
    k = np.arange(int(per.sum())) - np.repeat(np.cumsum(per) - per, per) + 1
    return np.stack([flat[first], flat[first + k], flat[first + k + 1]], axis=1)


def obj_original_texture(obj_path: Path, texture: Texture) -> Texture:
    """``texture`` with the image file's own bytes when the OBJ's ``.mtl`` names a PNG or JPEG
    of the same size (trimesh hands over decoded pixels, which would otherwise be re-encoded:
    slower, and lossy for a JPEG); ``texture`` itself when that file cannot be found."""
    image = _map_kd_file(obj_path)
    if image is None:
        return texture
    from PIL import Image, UnidentifiedImageError

    try:
        data = image.read_bytes()
        with Image.open(io.BytesIO(data)) as opened:
            fmt, size = (opened.format or "").upper(), opened.size
    except (OSError, UnidentifiedImageError):
        return texture
    media = {"PNG": "image/png", "JPEG": "image/jpeg"}.get(fmt)
    if media is None or size != (texture.width, texture.height):
        return texture
    return Texture(data, media, texture.width, texture.height)


def _map_kd_file(obj_path: Path) -> Path | None:
    """The image file the first ``map_Kd`` of the OBJ's material library names, if it exists
    (its name is the line's last token: options such as ``-s 1 1 1`` come before it)."""
    try:
        text = obj_path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return None
    libraries: list[str] = re.findall(r"^mtllib[ \t]+(.+?)\s*$", text, re.MULTILINE)
    for lib in libraries:
        mtl = obj_path.parent / lib.strip()
        try:
            names: list[str] = re.findall(
                r"^\s*map_Kd[ \t]+(.+?)\s*$",
                mtl.read_text(encoding="utf-8", errors="replace"),
                re.MULTILINE,
            )
        except OSError:
            continue
        for name in names:
            for candidate in (name.strip(), name.split()[-1]):
                # an exporter's absolute or Windows path: the image beside the .mtl will do
                base = PureWindowsPath(candidate).name
                for where in (mtl.parent / candidate, mtl.parent / base):
                    if where.is_file():
                        return where
    return None


def obj_file_texture(obj_path: Path, src: str) -> Texture | None:
    """The image the OBJ's material names, read here when trimesh found none (it does not
    follow a Windows path such as ``textures\\skin.png`` to the image beside the ``.mtl``)."""
    image = _map_kd_file(obj_path)
    if image is None:
        return None
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(image) as opened:
            opened.load()
            texture = texture_from_image(opened, src)
    except (OSError, UnidentifiedImageError):
        return None
    return None if texture is None else obj_original_texture(obj_path, texture)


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
