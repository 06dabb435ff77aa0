"""Colours for :class:`~server.core.render.raster.Fragments`: a face's texture, or smooth shading.

A face detector wants an image that looks like a photograph: the texture where the mesh has one
(sampled at the pixel's interpolated corner UVs, bilinear), else a skin tone lit by a
two-sided Lambert term over smoothly interpolated vertex normals (flat triangles give a
detector facets to chew on; two-sided because imported windings are often inward).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from server.core.render.raster import Fragments, View

SKIN = (0.86, 0.70, 0.60)
"""Base colour of an untextured render (RGB in [0, 1])."""
BACKGROUND = (40, 40, 46)
"""Background of every render (RGB bytes): dark, as a studio photograph."""


def vertex_normals(
    vertices: NDArray[np.float64], triangles: NDArray[np.int64]
) -> NDArray[np.float64]:
    """(V, 3) float64 unit normals: the area-weighted sum of the incident triangles' normals."""
    v = np.asarray(vertices, dtype=np.float64)
    face_n = np.cross(
        v[triangles[:, 1]] - v[triangles[:, 0]], v[triangles[:, 2]] - v[triangles[:, 0]]
    )
    normals = np.zeros_like(v)
    for corner in range(3):
        np.add.at(normals, triangles[:, corner], face_n)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    np.divide(normals, length, out=normals, where=length > 0)
    return normals


def shaded(
    frags: Fragments,
    normals: NDArray[np.float64],
    triangles: NDArray[np.int64],
    view: View,
    albedo: NDArray[np.float32] | None = None,
) -> NDArray[np.uint8]:
    """(H, W, 3) uint8: Lambert shading of ``normals`` (V, 3) times ``albedo`` ((H, W, 3)
    float32 in [0, 1], e.g. a sampled texture) or :data:`SKIN`."""
    covered = frags.covered
    image = np.empty((*frags.triangle.shape, 3), dtype=np.uint8)
    image[:] = BACKGROUND
    if not covered.any():
        return image
    tri = frags.triangle[covered]
    b = frags.bary[covered].astype(np.float64)
    n = np.einsum("nk,nkd->nd", b, normals[triangles[tri]])
    n = n @ view.rotation.T  # camera frame
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    light = np.array([0.25, 0.35, 1.0])
    light /= np.linalg.norm(light)
    intensity = 0.30 + 0.70 * np.abs(n @ light)
    base = np.asarray(SKIN) if albedo is None else albedo[covered].astype(np.float64)
    if albedo is not None:
        intensity = 0.55 + 0.45 * intensity  # a texture already carries its own shading
    rgb = base * intensity[:, None] if base.ndim == 2 else np.outer(intensity, base)
    image[covered] = np.clip(rgb * 255.0, 0, 255).astype(np.uint8)
    return image


def sample_texture(
    frags: Fragments, corner_uvs: NDArray[np.float32], texture: NDArray[np.uint8]
) -> NDArray[np.float32]:
    """(H, W, 3) float32 in [0, 1]: ``texture`` ((h, w, 3) uint8, row 0 at the top, UV v=0 at
    the bottom as OBJ and glTF-through-trimesh give it) sampled bilinearly at each covered
    pixel's UV, interpolated from ``corner_uvs`` (F, 3, 2). Background pixels are 0."""
    out = np.zeros((*frags.triangle.shape, 3), dtype=np.float32)
    covered = frags.covered
    if not covered.any():
        return out
    tri = frags.triangle[covered]
    uv = np.einsum("nk,nkd->nd", frags.bary[covered].astype(np.float64), corner_uvs[tri])
    h, w = texture.shape[:2]
    u = np.mod(uv[:, 0], 1.0) * (w - 1)
    v = (1.0 - np.mod(uv[:, 1], 1.0)) * (h - 1)
    x0 = np.floor(u).astype(np.int64)
    y0 = np.floor(v).astype(np.int64)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (u - x0)[:, None], (v - y0)[:, None]
    tex = texture.astype(np.float32) / 255.0
    top = tex[y0, x0] * (1 - fx) + tex[y0, x1] * fx
    bottom = tex[y1, x0] * (1 - fx) + tex[y1, x1] * fx
    out[covered] = top * (1 - fy) + bottom * fy
    return out
