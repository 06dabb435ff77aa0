"""Eyeballs: separate pieces of the mesh sitting in the eye sockets (docs/FDP.md, "Automatic
tagging").

A modelled head usually has its eyeballs as spheres of their own, not connected to the face
surface. A piece counts as an eyeball when its centre lies within :data:`SOCKET_RADIUS` eye
distances of the eye's centre (the mean of the tagged eye contour) and it is no wider than
:data:`MAX_WIDTH` eye distances. It becomes the rigid part ``left_eye`` / ``right_eye``
(pivot: its centroid), so the gaze FAPs 23-26 turn it, and the pupil 3.5 / 3.6 is put on its
front-most vertex. Without such pieces the FDP says there are none, and the pupils are kept
off the mesh at the iris centres Face Mesh found.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from protocol.feature_points import FeaturePoint
from server.core.fdp.auto.landmarks import APERTURE_RINGS
from server.core.mesh import Mesh

SOCKET_RADIUS = 0.35
MAX_WIDTH = 0.8


@dataclass(frozen=True, slots=True)
class Eyeball:
    """``name`` left_eye / right_eye, ``vertices`` (N,) int64, ``pivot`` (3,) mesh units,
    ``pupil``: the front-most vertex (0-based)."""

    name: str
    vertices: NDArray[np.int64]
    pivot: NDArray[np.float64]
    pupil: int


PUPIL_OF = {"left_eye": FeaturePoint(3, 5), "right_eye": FeaturePoint(3, 6)}


def find_eyeballs(
    mesh: Mesh,
    face: NDArray[np.bool_],
    landmark_points: NDArray[np.float64],
    front: NDArray[np.float64],
    iod: float,
) -> list[Eyeball]:
    """The eyeballs of ``mesh`` (not on ``face`` (V,) bool), from the (478, 3) fused landmarks."""
    labels = mesh.component_labels()
    face_labels = set(np.unique(labels[face]).tolist())
    pieces = [c for c in range(int(labels.max()) + 1) if c not in face_labels]
    found: list[Eyeball] = []
    taken: set[int] = set()
    for name, ring in (
        ("left_eye", APERTURE_RINGS["left eye"]),
        ("right_eye", APERTURE_RINGS["right eye"]),
    ):
        centre = landmark_points[list(ring)].mean(axis=0)
        best: tuple[float, int] | None = None
        for c in pieces:
            if c in taken:
                continue
            verts = mesh.vertices[labels == c]
            middle = verts.mean(axis=0)
            width = float(np.ptp(verts, axis=0).max())
            dist = float(np.linalg.norm(middle - centre))
            if (
                dist < SOCKET_RADIUS * iod
                and width < MAX_WIDTH * iod
                and (best is None or dist < best[0])
            ):
                best = (dist, c)
        if best is None:
            continue
        taken.add(best[1])
        vertices = np.flatnonzero(labels == best[1]).astype(np.int64)
        pupil = int(vertices[np.argmax(mesh.vertices[vertices] @ front)])
        found.append(Eyeball(name, vertices, mesh.vertices[vertices].mean(axis=0), pupil))
    return found
