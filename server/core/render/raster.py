"""A z-buffer rasteriser in NumPy that keeps, per pixel, which triangle it shows and where.

``fdp auto`` (docs/FDP.md, "Automatic tagging") renders a mesh, finds a face in the image, and
casts every landmark back onto the surface. So a render here is more than colours: each pixel
knows its triangle and its barycentric coordinates (:class:`Fragments`), and the caller turns
those into surface points, shades them with smooth normals, or samples a texture.

The camera is orthographic and looks down −z of its own frame (:class:`View`: a rotation of the
mesh, a centre and a scale), so a pixel's ray is a straight line along the camera's z. The work
is vectorised over candidate pixels: each triangle's screen bounding box is expanded into
samples, tested with barycentric coordinates, and the nearest sample per pixel wins. Cost grows
with the summed bounding-box area; a 200k-triangle head at 512² takes a few tenths of a second.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from server.errors import MeshError

MAX_SAMPLES_PER_PIXEL = 64
"""Candidate samples per image pixel beyond which a mesh is refused as degenerate on screen."""


@dataclass(frozen=True, slots=True)
class View:
    """An orthographic camera: ``rotation`` (3, 3) maps mesh axes to camera axes (x right, y up,
    z towards the camera), ``centre`` (3,) mesh units is the point at the image centre, and
    ``scale`` is pixels per mesh unit; the image is ``size`` × ``size`` pixels."""

    rotation: NDArray[np.float64]
    centre: NDArray[np.float64]
    scale: float
    size: int

    def project(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """(N, 3) mesh units -> (N, 3): x px right, y px down, z camera depth (towards us)."""
        cam = (np.asarray(points, dtype=np.float64) - self.centre) @ self.rotation.T
        out = np.empty_like(cam)
        out[:, 0] = cam[:, 0] * self.scale + self.size / 2.0
        out[:, 1] = self.size / 2.0 - cam[:, 1] * self.scale
        out[:, 2] = cam[:, 2]
        return out

    def unproject(
        self, pixels: NDArray[np.float64], depth: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """(N, 2) pixel positions and (N,) camera depths -> (N, 3) mesh units."""
        px = np.asarray(pixels, dtype=np.float64)
        cam = np.empty((len(px), 3))
        cam[:, 0] = (px[:, 0] - self.size / 2.0) / self.scale
        cam[:, 1] = (self.size / 2.0 - px[:, 1]) / self.scale
        cam[:, 2] = depth
        return np.asarray(cam @ self.rotation + self.centre, dtype=np.float64)

    @property
    def forward(self) -> NDArray[np.float64]:
        """(3,) the mesh direction pointing towards the camera (camera +z)."""
        return np.asarray(self.rotation[2], dtype=np.float64)


def framing(
    vertices: NDArray[np.float64], rotation: NDArray[np.float64], size: int, margin: float = 0.06
) -> View:
    """The :class:`View` with ``rotation`` that fits ``vertices`` (N, 3) in the image."""
    cam = np.asarray(vertices, dtype=np.float64) @ rotation.T
    lo, hi = cam.min(axis=0), cam.max(axis=0)
    extent = max(float(hi[0] - lo[0]), float(hi[1] - lo[1]), 1e-9)
    centre_cam = (lo + hi) / 2.0
    return View(
        rotation=np.asarray(rotation, dtype=np.float64),
        centre=np.asarray(centre_cam @ rotation, dtype=np.float64),
        scale=(1.0 - 2.0 * margin) * size / extent,
        size=size,
    )


@dataclass(frozen=True, slots=True)
class Fragments:
    """What each pixel of a render shows.

    ``triangle``: (H, W) int64, the triangle index, -1 for background. ``bary``: (H, W, 3)
    float32 barycentric coordinates of the pixel centre in that triangle. ``depth``: (H, W)
    float32 camera depth (towards the camera; -inf for background).
    """

    triangle: NDArray[np.int64]
    bary: NDArray[np.float32]
    depth: NDArray[np.float32]

    @property
    def covered(self) -> NDArray[np.bool_]:
        return np.asarray(self.triangle >= 0)


def rasterise(vertices: NDArray[np.float64], triangles: NDArray[np.int64], view: View) -> Fragments:
    """The :class:`Fragments` of ``triangles`` (F, 3) on ``vertices`` (V, 3) seen by ``view``."""
    size = view.size
    triangle = np.full(size * size, -1, dtype=np.int64)
    bary = np.zeros((size * size, 3), dtype=np.float32)
    depth = np.full(size * size, -np.inf, dtype=np.float32)
    p = view.project(vertices)[triangles]  # (F, 3, 3)
    planes, keep = _planes(p)
    samples = _samples(p, keep, size)
    if samples is not None:
        tri_of, px, py = samples
        hit = _nearest(planes, tri_of, px, py, size)
        if hit is not None:
            owner, pixel, l0, l1, z = hit
            triangle[pixel] = owner
            bary[pixel, 0], bary[pixel, 1] = l0, l1
            bary[pixel, 2] = 1.0 - l0 - l1
            depth[pixel] = z
    return Fragments(
        triangle.reshape(size, size), bary.reshape(size, size, 3), depth.reshape(size, size)
    )


def _planes(p: NDArray[np.float64]) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """(F, 9) float32 affine planes (two barycentric coordinates and the depth in the pixel
    position) of each triangle, and which triangles have a screen area."""
    ax, ay, az = p[:, 0, 0], p[:, 0, 1], p[:, 0, 2]
    bx, by, bz = p[:, 1, 0], p[:, 1, 1], p[:, 1, 2]
    qx, qy, qz = p[:, 2, 0], p[:, 2, 1], p[:, 2, 2]
    denom = (by - qy) * (ax - qx) + (qx - bx) * (ay - qy)
    keep = np.abs(denom) > 1e-12
    inv = np.zeros_like(denom)
    inv[keep] = 1.0 / denom[keep]
    a0, b0 = (by - qy) * inv, (qx - bx) * inv
    c0 = -(a0 * qx + b0 * qy)
    a1, b1 = (qy - ay) * inv, (ax - qx) * inv
    c1 = -(a1 * qx + b1 * qy)
    dz0, dz1 = az - qz, bz - qz
    planes = np.stack(
        [
            a0,
            b0,
            c0,
            a1,
            b1,
            c1,
            a0 * dz0 + a1 * dz1,
            b0 * dz0 + b1 * dz1,
            c0 * dz0 + c1 * dz1 + qz,
        ],
        axis=1,
    ).astype(np.float32)
    return planes, np.asarray(keep, dtype=np.bool_)


def _samples(
    p: NDArray[np.float64], keep: NDArray[np.bool_], size: int
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]] | None:
    """(triangle, x, y) of every pixel in the bounding box of every triangle on screen."""
    xs, ys = p[:, :, 0], p[:, :, 1]
    x0 = np.clip(np.floor(xs.min(axis=1) - 0.5), 0, size - 1).astype(np.int64)
    x1 = np.clip(np.ceil(xs.max(axis=1) - 0.5), 0, size - 1).astype(np.int64)
    y0 = np.clip(np.floor(ys.min(axis=1) - 0.5), 0, size - 1).astype(np.int64)
    y1 = np.clip(np.ceil(ys.max(axis=1) - 0.5), 0, size - 1).astype(np.int64)
    on = keep & (xs.max(axis=1) >= 0) & (xs.min(axis=1) < size)
    on &= (ys.max(axis=1) >= 0) & (ys.min(axis=1) < size)
    ids = np.flatnonzero(on)
    if len(ids) == 0:
        return None
    bw, bh = x1[ids] - x0[ids] + 1, y1[ids] - y0[ids] + 1
    area = bw * bh
    total = int(area.sum())
    if total > MAX_SAMPLES_PER_PIXEL * size * size:
        raise MeshError("the mesh is degenerate on screen (too many candidate pixels to render)")
    tri_of = np.repeat(ids, area)
    local = np.arange(total, dtype=np.int64) - np.repeat(np.cumsum(area) - area, area)
    width_of = np.repeat(bw, area)
    px = np.repeat(x0[ids], area) + local % width_of
    py = np.repeat(y0[ids], area) + local // width_of
    return tri_of, px, py


def _nearest(
    planes: NDArray[np.float32],
    tri_of: NDArray[np.int64],
    px: NDArray[np.int64],
    py: NDArray[np.int64],
    size: int,
) -> tuple[NDArray[np.int64], NDArray[np.int64], Any, Any, Any] | None:
    """(owner, flat pixel, l0, l1, depth) of the front-most inside sample at each pixel."""
    cx = px.astype(np.float32) + np.float32(0.5)
    cy = py.astype(np.float32) + np.float32(0.5)
    pl = planes[tri_of]
    l0 = pl[:, 0] * cx + pl[:, 1] * cy + pl[:, 2]
    l1 = pl[:, 3] * cx + pl[:, 4] * cy + pl[:, 5]
    eps = np.float32(-1e-5)
    inside = (l0 >= eps) & (l1 >= eps) & (l0 + l1 <= 1 - eps)
    if not inside.any():
        return None
    idx = np.flatnonzero(inside)
    z = pl[idx, 6] * cx[idx] + pl[idx, 7] * cy[idx] + pl[idx, 8]
    pixel = (py * size + px)[idx]
    # Front-most (largest z) sample per pixel, the first such sample on a tie: a z-buffer
    # filled with ufunc.at, ~25x faster than sorting by (pixel, -z).
    zbuf = np.full(size * size, -np.inf, dtype=np.float32)
    np.maximum.at(zbuf, pixel, z)
    front = np.flatnonzero(z == zbuf[pixel])
    first = np.full(size * size, len(idx), dtype=np.int64)
    np.minimum.at(first, pixel[front], front)
    covered = np.flatnonzero(first < len(idx))
    win = first[covered]
    pick = idx[win]
    return tri_of[pick], covered, l0[pick], l1[pick], z[win]
