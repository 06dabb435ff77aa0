"""One view of ``fdp auto``: render the mesh, find the face's landmarks, cast them onto the surface.

A landmark is a pixel; its surface point is what the ray through that pixel hits first. That is
wrong in three cases, all handled by taking instead the nearest *visible vertex of the face
surface* in the image (docs/FDP.md, "Automatic tagging"):

* the ray misses the mesh (a landmark in an open eye or mouth, over the background);
* it hits another part (an eyeball, teeth, hair cards): not the face component;
* it goes deep into a hole (the inside of the mouth, the back of the skull through an open eye):
  its hit lies well behind the front-most surface around the landmark.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from server.core.render.raster import Fragments, View, framing, rasterise
from server.core.render.shade import sample_texture, shaded

Detector = Callable[[NDArray[np.uint8]], NDArray[np.float32] | None]
"""(H, W, 3) uint8 RGB -> (478, 3) float32 landmarks (x, y normalised, y down), or None."""

HOLE_DEPTH = 0.04
"""A ray hit this far (× the head's size) behind the front surface around it is inside a hole."""
NEAREST_CANDIDATES = 32
"""Visible vertices considered, nearest first, for a landmark that fell into a hole."""
HOLE_WINDOW = 0.02
"""Half-width (× the image size) of the neighbourhood whose front-most depth a hit is judged by."""


@dataclass(frozen=True, slots=True)
class Scene:
    """What every view renders: the mesh and how it looks.

    ``vertices`` (V, 3) float64 and ``triangles`` (F, 3) int64 as the mesh has them;
    ``normals`` (V, 3) smooth vertex normals; ``face`` (V,) bool, the vertices of the face
    surface (the component carrying the face; other parts are never a landmark's vertex);
    ``corner_uvs`` (F, 3, 2) and ``texture`` (h, w, 3) uint8 when the mesh is textured;
    ``size``: the head's extent in mesh units (the longest bounding-box side);
    ``used``: (U, 3) the positions of the vertices the triangles use (what a view frames).
    """

    vertices: NDArray[np.float64]
    triangles: NDArray[np.int64]
    normals: NDArray[np.float64]
    face: NDArray[np.bool_]
    corner_uvs: NDArray[np.float32] | None
    texture: NDArray[np.uint8] | None
    size: float
    used: NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class ViewResult:
    """A view in which a face was found.

    ``rotation``: (3, 3) mesh -> camera. ``pixels``: (478, 2) landmark pixels.
    ``points``: (478, 3) float64 surface points, mesh units. ``snapped``: (478,) bool, the
    landmark fell in a hole or on another part and took the nearest visible face vertex.
    ``mp_depth``: (478,) MediaPipe's own relative depth (towards the camera), in pixels.
    ``surface_depth``: (478,) the render's depth at each point, in pixels.
    """

    rotation: NDArray[np.float64]
    pixels: NDArray[np.float64]
    points: NDArray[np.float64]
    snapped: NDArray[np.bool_]
    mp_depth: NDArray[np.float64]
    surface_depth: NDArray[np.float64]
    image: NDArray[np.uint8]
    camera: View
    frags: Fragments


def render(
    scene: Scene, rotation: NDArray[np.float64], size: int
) -> tuple[View, Fragments, NDArray[np.uint8]]:
    """Render ``scene`` seen through ``rotation`` (mesh -> camera) at ``size``² pixels."""
    view = framing(scene.used, rotation, size)
    frags = rasterise(scene.vertices, scene.triangles, view)
    albedo = None
    if scene.texture is not None and scene.corner_uvs is not None:
        albedo = sample_texture(frags, scene.corner_uvs, scene.texture)
    image = shaded(frags, scene.normals, scene.triangles, view, albedo)
    return view, frags, image


def look(
    scene: Scene, rotation: NDArray[np.float64], size: int, detect: Detector
) -> ViewResult | None:
    """Render, detect, cast back: the view's :class:`ViewResult`, or None when no face is found."""
    view, frags, image = render(scene, rotation, size)
    landmarks = detect(image)
    if landmarks is None:
        return None
    lm = np.asarray(landmarks, dtype=np.float64)
    pixels = lm[:, :2] * size
    points, snapped, depth = cast(scene, view, frags, pixels)
    return ViewResult(
        rotation=np.asarray(rotation, dtype=np.float64),
        pixels=pixels,
        points=points,
        snapped=snapped,
        mp_depth=-lm[:, 2] * size,
        surface_depth=depth * view.scale,
        image=image,
        camera=view,
        frags=frags,
    )


def recast(scene: Scene, seen: ViewResult) -> ViewResult:
    """``seen`` cast again onto ``scene`` (a narrower face surface), without rendering again."""
    points, snapped, depth = cast(scene, seen.camera, seen.frags, seen.pixels)
    return ViewResult(
        rotation=seen.rotation,
        pixels=seen.pixels,
        points=points,
        snapped=snapped,
        mp_depth=seen.mp_depth,
        surface_depth=depth * seen.camera.scale,
        image=seen.image,
        camera=seen.camera,
        frags=seen.frags,
    )


def cast(
    scene: Scene, view: View, frags: Fragments, pixels: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
    """(N, 3) surface points of (N, 2) landmark ``pixels``, (N,) which were snapped to the
    nearest visible face vertex, and (N,) their camera depths (mesh units)."""
    size = view.size
    ix = np.clip(np.floor(pixels[:, 0]).astype(np.int64), 0, size - 1)
    iy = np.clip(np.floor(pixels[:, 1]).astype(np.int64), 0, size - 1)
    tri = frags.triangle[iy, ix]
    depth = frags.depth[iy, ix].astype(np.float64)
    front = _front_depth(frags.depth, ix, iy, max(1, round(HOLE_WINDOW * size)))
    on_face = np.zeros(len(pixels), dtype=bool)
    hit = tri >= 0
    on_face[hit] = scene.face[scene.triangles[tri[hit]]].all(axis=1)
    bad = ~hit | ~on_face | (depth < front - HOLE_DEPTH * scene.size)
    points = view.unproject(pixels, np.where(bad, 0.0, depth))
    if bad.any():
        vertex = _visible_face_vertices(scene, view, frags)
        proj = view.project(scene.vertices[vertex])
        from scipy.spatial import cKDTree

        k = min(NEAREST_CANDIDATES, len(vertex))
        _, near = cKDTree(proj[:, :2]).query(pixels[bad], k=k)
        near = np.asarray(near, dtype=np.int64).reshape(-1, k)
        # The first of the nearest that lies on the front surface, not seen through the hole
        # (the back of the skull through an open eye).
        front_ok = proj[near, 2] >= (front[bad] - HOLE_DEPTH * scene.size)[:, None]
        pick = np.where(front_ok.any(axis=1), front_ok.argmax(axis=1), 0)
        chosen = near[np.arange(len(near)), pick]
        points[bad] = scene.vertices[vertex[chosen]]
        depth[bad] = proj[chosen, 2]
    return points, bad, depth


def _front_depth(
    depth: NDArray[np.float32], ix: NDArray[np.int64], iy: NDArray[np.int64], radius: int
) -> NDArray[np.float64]:
    """(N,) the front-most (largest) depth within ``radius`` pixels of each (ix, iy)."""
    size = depth.shape[0]
    out = np.full(len(ix), -np.inf)
    for n, (x, y) in enumerate(zip(ix.tolist(), iy.tolist(), strict=True)):
        window = depth[
            max(0, y - radius) : min(size, y + radius + 1),
            max(0, x - radius) : min(size, x + radius + 1),
        ]
        out[n] = float(window.max())
    return out


def _visible_face_vertices(scene: Scene, view: View, frags: Fragments) -> NDArray[np.int64]:
    """(K,) the face vertices of the triangles that own at least one pixel of the render."""
    shown = np.unique(frags.triangle[frags.covered])
    corners = np.unique(scene.triangles[shown])
    visible: NDArray[np.int64] = corners[scene.face[corners]].astype(np.int64)
    if visible.size == 0:
        visible = np.flatnonzero(scene.face).astype(np.int64)
    return visible
