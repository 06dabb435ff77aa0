"""A textured demo face for the texture tests: the demo face written as OBJ + mtl + PNG, with a
UV seam down its midline, and its FDP.

The texture is two colours, :data:`LEFT_RGB` on the image's right half and :data:`RIGHT_RGB`
on its left half (u < 0.5). Triangles on the face's left (+x, the viewer's right in a front
view) take their UVs from the image's right half, those on its right from the left half, so
every vertex on the midline carries two UVs: a seam, with no vertex split in the file.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from server.core.demo.face import demo_fdp, demo_mesh
from server.core.fdp.model import save_fdp
from server.core.mesh import Mesh, write_obj
from server.core.texture import Texture

LEFT_RGB = (40, 90, 210)
"""Colour of the face's left half (+x): blue."""
RIGHT_RGB = (210, 60, 40)
"""Colour of the face's right half (-x): red."""
TEXTURE_SIZE = 64


@dataclass(frozen=True)
class TexturedFace:
    """The files of the textured demo face and how many of its vertices lie on the seam."""

    obj: Path
    mtl: Path
    image: Path
    fdp: Path
    seam_vertices: int


def two_colour_png(size: int = TEXTURE_SIZE) -> bytes:
    """A PNG whose left half is :data:`RIGHT_RGB` and right half :data:`LEFT_RGB`."""
    from PIL import Image

    pixels = np.empty((size, size, 3), dtype=np.uint8)
    pixels[:, : size // 2] = RIGHT_RGB
    pixels[:, size // 2 :] = LEFT_RGB
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, format="PNG")
    return buffer.getvalue()


def seam_corner_uvs(vertices: NDArray[np.float64], faces: NDArray[np.int64]) -> NDArray[np.float32]:
    """(F, 3, 2) UVs: each triangle maps into the image half of its side of the midline."""
    x, y = vertices[:, 0], vertices[:, 1]
    span_x = float(np.abs(x).max()) or 1.0
    lo, hi = float(y.min()), float(y.max())
    left = x[faces].mean(axis=1) > 0  # (F,) the triangle lies on the face's left
    u = np.where(left[:, None], 0.75, 0.25) + 0.2 * x[faces] / span_x
    v = 0.05 + 0.9 * (y[faces] - lo) / max(hi - lo, 1e-9)
    return np.stack([u, v], axis=2).astype(np.float32)


def write_textured_demo(folder: Path, name: str = "textured") -> TexturedFace:
    """Write the textured demo face into ``folder``: ``<name>.obj`` + ``.mtl`` + ``.png`` and
    ``<name>.fdp.json`` (the demo FDP: the vertex order is the demo face's)."""
    base = demo_mesh()
    corners = seam_corner_uvs(base.vertices, base.faces)
    texture = Texture(two_colour_png(), "image/png", TEXTURE_SIZE, TEXTURE_SIZE)
    mesh = Mesh(base.vertices, base.faces, corner_uvs=corners, texture=texture)
    obj = folder / f"{name}.obj"
    _, mtl, image = write_obj(mesh, obj, material=True)
    fdp = folder / f"{name}.fdp.json"
    save_fdp(demo_fdp(base), fdp)
    left = corners[:, 0, 0] > 0.5
    on_left = np.zeros(base.vertex_count, dtype=bool)
    on_right = np.zeros(base.vertex_count, dtype=bool)
    on_left[base.faces[left]] = True
    on_right[base.faces[~left]] = True
    return TexturedFace(obj, mtl, image, fdp, int((on_left & on_right).sum()))


def demo_vertex_uvs() -> NDArray[np.float64]:
    """(V, 2) one UV per vertex of the demo face: that of its first corner (what a GLB keeps)."""
    base = demo_mesh()
    uv = np.zeros((base.vertex_count, 2))
    uv[base.faces.ravel()] = seam_corner_uvs(base.vertices, base.faces).reshape(-1, 2)
    return uv


def textured_demo_glb(image: Path) -> bytes:
    """The demo face as a GLB with ``image`` as its base colour: one UV per vertex (that of its
    first corner; glTF would split seam vertices otherwise, changing the demo FDP's indices)."""
    import trimesh
    from PIL import Image

    base = demo_mesh()
    uv = demo_vertex_uvs()
    with Image.open(image) as opened:
        material = trimesh.visual.material.PBRMaterial(baseColorTexture=opened.copy())  # type: ignore[no-untyped-call]
    glb = trimesh.Trimesh(
        base.vertices,
        base.faces,
        visual=trimesh.visual.TextureVisuals(uv=uv, material=material),  # type: ignore[no-untyped-call]
        process=False,
    ).export(file_type="glb")
    assert isinstance(glb, bytes)
    return glb
