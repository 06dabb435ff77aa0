"""The Python viewer's renderer: a flat-shaded z-buffer rasteriser in NumPy, and PNG output.

A face with a texture (UVs per triangle corner and an image, PROTOCOL.md §3.4.1) is drawn with
it: each pixel samples the image at the UV interpolated over its triangle's corners, so a
seam is exact, lit by the same flat Lambert term. A face without one is drawn in a skin tone.

Rendering is the same in a window and headless: this machine class has no GPU (Mesa llvmpipe
at best) and CI has no display, so a CPU renderer gives pixel-identical, testable snapshots
everywhere (``--headless``, saved with Pillow), and the window just shows the rendered image as
a texture.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from client.errors import ClientError
from client.geometry import Geometry

MIN_IMAGE_SIZE: Final = 16
MAX_IMAGE_SIZE: Final = 4096


def check_image_size(size: int) -> None:
    """Refuse an image size the renderer cannot take, before any connection is made."""
    if not MIN_IMAGE_SIZE <= size <= MAX_IMAGE_SIZE:
        raise ClientError(f"--size must be {MIN_IMAGE_SIZE}..{MAX_IMAGE_SIZE} pixels, got {size}")


class SoftwareRenderer:
    """A flat-shaded z-buffer rasteriser in NumPy: deterministic pixels with no GPU or display.

    Orthographic camera looking down −z at the face (+z comes out of the face), framed once on
    the neutral mesh so that frames of one stream are comparable pixel for pixel. Lighting is
    two-sided Lambert from a fixed direction plus ambient, so inconsistent triangle winding in
    imported meshes does not blank half the face.

    The work is vectorised over candidate pixels: every triangle's screen bounding box is
    expanded into pixel samples, tested with barycentric coordinates, and the nearest sample per
    pixel wins. Cost grows with the summed bounding-box area (≈ image area × depth complexity),
    a few tens of ms for a 1–10 k-triangle face at 512².

    Args:
        triangles: (F, 3) integer vertex indices.
        neutral: (V, 3) float, mesh units; its vertices the triangles use fix the framing.
        width, height: image size in pixels.
        corner_uvs: (F, 3, 2) float UV of each triangle corner (v up the image), with
        texture: (H, W, 3) uint8 RGB image (row 0 at the top): the face is drawn textured.
    """

    def __init__(
        self,
        triangles: NDArray[np.integer[Any]],
        neutral: NDArray[np.floating[Any]],
        width: int = 512,
        height: int = 512,
        *,
        margin: float = 0.08,
        corner_uvs: NDArray[np.floating[Any]] | None = None,
        texture: NDArray[np.uint8] | None = None,
    ) -> None:
        tri = np.ascontiguousarray(triangles, dtype=np.int64)
        base = np.asarray(neutral, dtype=np.float64)
        if tri.ndim != 2 or tri.shape[1] != 3:
            raise ValueError(f"triangles must be (F, 3), got {tri.shape}")
        if base.ndim != 2 or base.shape[1] != 3 or len(base) == 0:
            raise ValueError(f"neutral vertices must be (V, 3), got {base.shape}")
        if len(tri) and (tri.min() < 0 or tri.max() >= len(base)):
            raise ValueError(f"triangle indices must be in 0..{len(base) - 1}")
        if not (
            MIN_IMAGE_SIZE <= width <= MAX_IMAGE_SIZE and MIN_IMAGE_SIZE <= height <= MAX_IMAGE_SIZE
        ):
            raise ValueError(
                f"image size must be {MIN_IMAGE_SIZE}..{MAX_IMAGE_SIZE} pixels, "
                f"got {width}×{height}"
            )
        self.triangles = tri
        self.corner_uvs: NDArray[np.float64] | None = None
        self.texture: NDArray[np.uint8] | None = None
        if corner_uvs is not None and texture is not None:
            uv = np.asarray(corner_uvs, dtype=np.float64)
            if uv.shape != (len(tri), 3, 2):
                raise ValueError(f"corner_uvs must be ({len(tri)}, 3, 2), got {uv.shape}")
            if texture.ndim != 3 or texture.shape[2] != 3 or texture.dtype != np.uint8:
                raise ValueError(f"texture must be (H, W, 3) uint8, got {texture.shape}")
            self.corner_uvs, self.texture = uv, np.ascontiguousarray(texture)
        self.vertex_count = len(base)
        self.width = width
        self.height = height
        # Framed on the vertices the triangles use: a head's file may carry unused points
        # (the Greta head's bounding-box corners) that would shrink the face on screen.
        used = base[np.unique(tri)] if len(tri) else base
        lo = used.min(axis=0)
        hi = used.max(axis=0)
        self._center = (lo + hi) / 2.0
        extent = max(float(hi[0] - lo[0]), float(hi[1] - lo[1]), 1e-9)
        self._scale = (1.0 - 2 * margin) * min(width, height) / extent
        light = np.array([0.35, 0.45, 1.0])
        self._light = light / np.linalg.norm(light)

    def project(self, vertices: NDArray[np.floating[Any]]) -> NDArray[np.float64]:
        """(V, 3) mesh units -> (V, 3) screen (x px right, y px down, z mesh units toward us)."""
        v = np.asarray(vertices, dtype=np.float64) - self._center
        out = np.empty_like(v)
        out[:, 0] = v[:, 0] * self._scale + self.width / 2.0
        out[:, 1] = self.height / 2.0 - v[:, 1] * self._scale
        out[:, 2] = v[:, 2]
        return np.asarray(out, dtype=np.float64)

    def render(
        self,
        vertices: NDArray[np.floating[Any]],
        *,
        color: tuple[float, float, float] = (0.86, 0.72, 0.62),
        background: tuple[int, int, int] = (24, 26, 32),
    ) -> NDArray[np.uint8]:
        """Rasterise the mesh posed at ``vertices`` (V, 3) -> (height, width, 3) uint8 RGB."""
        if vertices.shape != (self.vertex_count, 3):
            raise ValueError(f"vertices must be ({self.vertex_count}, 3), got {vertices.shape}")
        image = np.empty((self.height, self.width, 3), dtype=np.uint8)
        image[:] = background
        if len(self.triangles) == 0:
            return image
        world = np.asarray(vertices, dtype=np.float64)
        p = self.project(world)[self.triangles]  # (F, 3 corners, 3)
        keep, intensity = self._shading(world[self.triangles])
        planes, keep = _planes(p, keep)
        samples = self._samples(p, keep)
        if samples is None:
            return image
        owner, pixel, bary = _nearest(planes, *samples, self.width)
        if owner is None:
            return image
        if self.corner_uvs is not None and self.texture is not None:
            albedo = _sample(self.texture, self.corner_uvs[owner], bary)
            # the image carries its own shading: the light only modulates it
            rgb = albedo * (0.55 + 0.45 * intensity[owner])[:, None]
        else:
            rgb = np.outer(intensity[owner], color)
        image.reshape(-1, 3)[pixel] = np.clip(rgb * 255.0, 0, 255).astype(np.uint8)
        return image

    def _shading(self, w: NDArray[np.float64]) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
        """(F,) whether each triangle has an area, and its two-sided Lambert intensity."""
        normals = np.cross(w[:, 1] - w[:, 0], w[:, 2] - w[:, 0])
        length = np.linalg.norm(normals, axis=1)
        keep = length > 0
        shade = np.zeros(len(w))
        shade[keep] = np.abs(normals[keep] @ self._light) / length[keep]
        return keep, 0.25 + 0.75 * shade

    def _samples(
        self, p: NDArray[np.float64], keep: NDArray[np.bool_]
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]] | None:
        """(triangle, x, y) of every pixel in the screen bounding box of every triangle on
        screen, or None when none is."""
        x0 = np.clip(np.floor(p[:, :, 0].min(axis=1)), 0, self.width - 1).astype(np.int64)
        x1 = np.clip(np.ceil(p[:, :, 0].max(axis=1)), 0, self.width - 1).astype(np.int64)
        y0 = np.clip(np.floor(p[:, :, 1].min(axis=1)), 0, self.height - 1).astype(np.int64)
        y1 = np.clip(np.ceil(p[:, :, 1].max(axis=1)), 0, self.height - 1).astype(np.int64)
        bw = x1 - x0 + 1
        bh = y1 - y0 + 1
        on_screen = keep & (p[:, :, 0].max(axis=1) >= 0) & (p[:, :, 0].min(axis=1) < self.width)
        on_screen &= (p[:, :, 1].max(axis=1) >= 0) & (p[:, :, 1].min(axis=1) < self.height)
        ids = np.flatnonzero(on_screen)
        if len(ids) == 0:
            return None
        area = bw[ids] * bh[ids]
        total = int(area.sum())
        if total > 64 * self.width * self.height:
            raise ValueError("the mesh is degenerate on screen (too many candidate pixels)")
        tri_of = np.repeat(ids, area)
        # Position of each sample inside its triangle's bounding box.
        local = np.arange(total, dtype=np.int64) - np.repeat(np.cumsum(area) - area, area)
        width_of = bw[tri_of]
        px = x0[tri_of] + local % width_of
        py = y0[tri_of] + local // width_of
        return tri_of, px, py


def _planes(
    p: NDArray[np.float64], keep: NDArray[np.bool_]
) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """(F, 9) float32 affine planes of each triangle (two barycentric coordinates and the
    depth, in the pixel position), and ``keep`` without the triangles of no screen area.

    Per triangle, the barycentric coordinates and the depth are affine in the pixel position:
    precomputed once, each candidate pixel costs 3 dot products.
    """
    ax, ay, az = p[:, 0, 0], p[:, 0, 1], p[:, 0, 2]
    bx, by, bz = p[:, 1, 0], p[:, 1, 1], p[:, 1, 2]
    qx, qy, qz = p[:, 2, 0], p[:, 2, 1], p[:, 2, 2]
    denom = (by - qy) * (ax - qx) + (qx - bx) * (ay - qy)
    keep = keep & (np.abs(denom) > 1e-12)
    inv = np.zeros_like(denom)
    inv[keep] = 1.0 / denom[keep]
    # l0 = a0·x + b0·y + c0, l1 likewise, l2 = 1 − l0 − l1, z = l0·az + l1·bz + l2·qz
    a0, b0 = (by - qy) * inv, (qx - bx) * inv
    c0 = -(a0 * qx + b0 * qy)
    a1, b1 = (qy - ay) * inv, (ax - qx) * inv
    c1 = -(a1 * qx + b1 * qy)
    planes = np.stack(
        [
            a0,
            b0,
            c0,
            a1,
            b1,
            c1,
            a0 * (az - qz) + a1 * (bz - qz),
            b0 * (az - qz) + b1 * (bz - qz),
            c0 * (az - qz) + c1 * (bz - qz) + qz,
        ],
        axis=1,
    ).astype(np.float32)
    return planes, keep


def _nearest(
    planes: NDArray[np.float32],
    tri_of: NDArray[np.int64],
    px: NDArray[np.int64],
    py: NDArray[np.int64],
    width: int,
) -> tuple[NDArray[np.int64] | None, NDArray[np.int64], NDArray[np.float32]]:
    """(owner triangle, flat pixel index, (N, 2) its first two barycentric coordinates) of the
    nearest sample inside a triangle at each covered pixel; (None, empty, empty) when no
    sample is inside one."""
    cx = px.astype(np.float32) + np.float32(0.5)
    cy = py.astype(np.float32) + np.float32(0.5)
    pl = planes[tri_of]  # (N, 9)
    l0 = pl[:, 0] * cx + pl[:, 1] * cy + pl[:, 2]
    l1 = pl[:, 3] * cx + pl[:, 4] * cy + pl[:, 5]
    eps = np.float32(-1e-6)
    inside = (l0 >= eps) & (l1 >= eps) & (l0 + l1 <= 1 - eps)
    if not inside.any():
        return None, np.zeros(0, dtype=np.int64), np.zeros((0, 2), dtype=np.float32)
    depth = (pl[:, 6] * cx + pl[:, 7] * cy + pl[:, 8])[inside]
    pixel = (py * width + px)[inside]
    owner = tri_of[inside]
    # Nearest (largest z) sample per pixel: one sort on pixel-major, depth-minor keys.
    zmin, zmax = float(depth.min()), float(depth.max())
    span = zmax - zmin if zmax > zmin else 1.0
    rank = ((zmax - depth) * (float(2**20 - 1) / span)).astype(np.int64)
    order = np.argsort((pixel << 20) | rank, kind="stable")
    pixel = pixel[order]
    first = np.ones(len(pixel), dtype=bool)
    first[1:] = pixel[1:] != pixel[:-1]
    won = order[first]
    bary = np.stack([l0[inside][won], l1[inside][won]], axis=1)
    return owner[won], pixel[first], bary


def _sample(
    texture: NDArray[np.uint8], uv: NDArray[np.float64], bary: NDArray[np.float32]
) -> NDArray[np.float64]:
    """(N, 3) RGB in [0, 1]: ``texture`` at the UV interpolated from each pixel's triangle
    corners ``uv`` (N, 3, 2) with its barycentric coordinates (N, 2), nearest texel, wrapped."""
    b = np.clip(bary.astype(np.float64), 0.0, 1.0)
    weights = np.stack([b[:, 0], b[:, 1], np.clip(1.0 - b[:, 0] - b[:, 1], 0.0, 1.0)], axis=1)
    at = np.einsum("nk,nkd->nd", weights, uv)
    h, w = texture.shape[:2]
    x = np.clip((np.mod(at[:, 0], 1.0) * w).astype(np.int64), 0, w - 1)
    y = np.clip(((1.0 - np.mod(at[:, 1], 1.0)) * h).astype(np.int64), 0, h - 1)
    return np.asarray(texture[y, x], dtype=np.float64) / 255.0


def renderer_for(geometry: Geometry, width: int, height: int) -> SoftwareRenderer:
    """The renderer of a fetched face: textured when it has a texture."""
    return SoftwareRenderer(
        geometry.triangles,
        geometry.vertices,
        width,
        height,
        corner_uvs=geometry.corner_uvs,
        texture=geometry.texture,
    )


def draw_overlay(image: NDArray[np.uint8], lines: list[str]) -> NDArray[np.uint8]:
    """``image`` with ``lines`` of text drawn top-left (Pillow's built-in font)."""
    from PIL import Image, ImageDraw

    pil = Image.fromarray(image)
    draw = ImageDraw.Draw(pil)
    for row, text in enumerate(lines):
        draw.text((8, 6 + 14 * row), text, fill=(240, 240, 240))
    return np.asarray(pil, dtype=np.uint8)


def save_png(image: NDArray[np.uint8], path: Path) -> None:
    """Write an (H, W, 3) uint8 image as PNG."""
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(path, format="PNG")
