"""``fdp auto``: tag a head's MPEG-4 feature points with no hand work (docs/FDP.md,
"Automatic tagging").

:func:`auto_tag` renders the mesh, finds the face and its orientation
(:mod:`server.core.fdp.auto.search`), fuses the landmarks of several views
(:mod:`server.core.fdp.auto.consensus`), puts each feature point on a vertex of the face surface
with a confidence, and finds the eyeballs (:mod:`server.core.fdp.auto.eyes`) and the faces that
close the mouth and eyes (:mod:`server.core.fdp.auto.apertures`). The detector is handed in
(MediaPipe Face Mesh from ``client.tracking.facemesh`` in the command and the upload child), so
this core stays free of it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from protocol.feature_points import FeaturePoint
from server.core.fdp.auto.consensus import Fused, fuse, mirror_plane, symmetrise
from server.core.fdp.auto.landmarks import PUPILS, feature_landmarks
from server.core.fdp.auto.orient import eye_distance
from server.core.fdp.auto.placement import Placed, place_points
from server.core.fdp.auto.search import Found, Progress, consensus_views, find_face
from server.core.fdp.auto.views import Detector, Scene, ViewResult, recast
from server.core.mesh import Mesh
from server.core.render.shade import vertex_normals
from server.errors import FdpError


@dataclass
class AutoResult:
    """What :func:`auto_tag` found.

    ``points``: feature point -> vertex (0-based) on the face surface; ``confidence``: feature
    point -> [0, 1]; ``pupils``: 3.5/3.6 -> (3,) position when they are not on an eyeball
    (kept off the mesh). ``frame``: (3, 3) rows, the face's left, up and front in mesh axes.
    ``symmetric``: the mesh is its own mirror image and the points were symmetrised.
    ``notes``: what the user should know (also in the FDP's comment). ``seconds``: per stage.
    """

    points: dict[FeaturePoint, int]
    confidence: dict[FeaturePoint, float]
    pupils: dict[FeaturePoint, NDArray[np.float64]]
    frame: NDArray[np.float64]
    symmetric: bool
    face_vertices: NDArray[np.bool_]
    landmark_points: NDArray[np.float64]
    """(478, 3) fused landmark surface points, mesh units (for the rings and the eyes)."""
    eye_distance: float
    views: int
    dropped_views: int
    notes: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)


def scene_of(mesh: Mesh, face: NDArray[np.bool_] | None = None, *, textured: bool = True) -> Scene:
    """The :class:`Scene` of ``mesh`` (its texture when it has one, unless ``textured`` is
    False); ``face`` (V,) bool marks the face surface (default: every used vertex)."""
    used = mesh.used_vertices()
    if face is None:
        face = np.zeros(mesh.vertex_count, dtype=bool)
        face[used] = True
    texture = getattr(mesh, "texture", None) if textured else None
    return Scene(
        vertices=mesh.vertices,
        triangles=mesh.faces,
        normals=vertex_normals(mesh.vertices, mesh.faces),
        face=face,
        corner_uvs=getattr(mesh, "corner_uvs", None) if texture is not None else None,
        texture=None if texture is None else texture.pixels(),
        size=float(np.ptp(mesh.vertices[used], axis=0).max()),
        used=mesh.vertices[used],
    )


def _find(mesh: Mesh, detect: Detector, report: Progress) -> tuple[Scene, Found, bool]:
    """The scene the face was found on, the face's frame, and whether the texture had to be
    left out: a texture that does not look like a face (a flat colour map, a UV test pattern)
    hides the face the shape shows."""
    scene = scene_of(mesh)
    try:
        return scene, find_face(scene, detect, report), False
    except FdpError:
        if scene.texture is None:
            raise
    scene = scene_of(mesh, textured=False)
    return scene, find_face(scene, detect, report), True


def _face_component(mesh: Mesh, points: NDArray[np.float64]) -> NDArray[np.bool_]:
    """(V,) the vertices of the connected piece that carries most landmarks."""
    labels = mesh.component_labels()
    vertex, _ = mesh.nearest_vertices(points)
    ids, counts = np.unique(labels[vertex], return_counts=True)
    return np.asarray(labels == ids[np.argmax(counts)])


def auto_tag(mesh: Mesh, detect: Detector, progress: Progress | None = None) -> AutoResult:
    """Tag ``mesh``'s feature points; :class:`~server.errors.FdpError` when no face can be
    found reliably (the message says why and what to do)."""
    report = progress or (lambda stage, done, total: None)
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    scene, found, shaded = _find(mesh, detect, report)
    seconds["orient"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    views, dropped = consensus_views(scene, found.frame, detect, report)
    # Which piece is the face is known once the views are cast: cast them again onto it
    # alone, so no landmark lands on an eyeball, teeth or hair.
    face = _face_component(mesh, np.median(np.stack([v.points for v in views]), axis=0))
    used = np.zeros(mesh.vertex_count, dtype=bool)
    used[mesh.used_vertices()] = True
    if not face[used].all():
        scene = scene_of(mesh, face, textured=not shaded)
        views = [recast(scene, v) for v in views]
    seconds["views"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    fused, iod = _fuse(scene, views)
    normal, offset, symmetric = mirror_plane(
        mesh.vertices[face], found.frame, fused.points, scene.size
    )
    if symmetric:
        fused = symmetrise(fused, normal, offset)
    placed = place_points(mesh, face, fused, found.frame, iod)
    seconds["place"] = time.perf_counter() - t2
    report("place", 1, 1)
    notes = _notes(found.orientations_tried, found.rejected, len(views), dropped, symmetric)
    if shaded:
        notes.append(
            "no face was found on the textured renders (the texture does not look like skin): "
            "the points were found on the shaded mesh"
        )
    return AutoResult(
        points=placed.vertices,
        confidence=placed.confidence,
        pupils=_pupils(fused, placed),
        frame=found.frame,
        symmetric=symmetric,
        face_vertices=face,
        landmark_points=fused.points,
        eye_distance=iod,
        views=len(views),
        dropped_views=dropped,
        notes=notes + placed.notes,
        seconds=seconds,
    )


def _fuse(scene: Scene, views: list[ViewResult]) -> tuple[Fused, float]:
    from scipy.spatial import cKDTree

    tree = cKDTree(scene.vertices[scene.face])
    face_index = np.flatnonzero(scene.face)
    normals = []
    for v in views:
        _, idx = tree.query(v.points)
        normals.append(scene.normals[face_index[np.asarray(idx)]])
    median = np.median(np.stack([v.points for v in views]), axis=0)
    iod = eye_distance(median)
    return fuse(views, np.stack(normals), iod), iod


def _pupils(fused: Fused, placed: Placed) -> dict[FeaturePoint, NDArray[np.float64]]:
    marks = feature_landmarks()
    return {fp: fused.points[marks[fp]].copy() for fp in PUPILS if fp not in placed.vertices}


def _notes(tried: int, rejected: int, views: int, dropped: int, symmetric: bool) -> list[str]:
    notes = [
        f"face found after {tried} of 24 orientations ({rejected} implausible readings rejected)"
    ]
    notes.append(f"{views} views fused ({dropped} dropped as disagreeing)")
    if symmetric:
        notes.append("the mesh is mirror-symmetric: left and right points were averaged")
    return notes


Tagger = Callable[[Mesh], AutoResult]
