"""Fused landmarks -> feature points on vertices of the face surface, each with a confidence.

Most points take the face vertex nearest their fused landmark. Two follow MPEG-4's own
definition where the landmark map is known to differ (the issue's feasibility test, docs/FDP.md):

* 9.3 "nose tip" is the front-most vertex (along the face's front axis) within a fifth of an
  eye distance of landmark 4;
* 2.10 "chin boss" is the front-most vertex of the chin within the same radius of landmark 199.

The eye corners and the subnasale lie in a fold of the surface: each is the most recessed vertex
near its landmark (:data:`CREASES`).

Two feature points never share a vertex: the less confident one moves to its next nearest free
vertex. The confidence (0-1) of a point is the product of what is known about its landmark
(:data:`BASE_CONFIDENCE`: a sharp corner or midpoint, a contour point, or an approximate area),
how well the views agreed (``exp(-spread / SPREAD_SCALE)``) and how often the landmark fell
into a hole and took the nearest visible vertex instead. Points below :data:`LOW_CONFIDENCE`
are flagged for review by ``fdp check`` and the page.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from protocol.feature_points import FeaturePoint
from server.core.fdp.auto.apertures import open_loops
from server.core.fdp.auto.consensus import Fused
from server.core.fdp.auto.landmarks import PUPILS, feature_landmarks, is_precise
from server.core.fdp.auto.orient import snapped_frame
from server.core.fdp.check import LOW_CONFIDENCE  # noqa: F401 (the threshold the docstring names)
from server.core.mesh import Mesh

SPREAD_SCALE = 0.12
"""Views that scatter a landmark by this much (× the eye distance) cost it 1/e of its confidence."""
APPROXIMATE = frozenset(
    {"2.11", "2.12", "2.13", "2.14", "3.9", "3.10", "3.13", "3.14", "5.1", "5.2", "5.3", "5.4",
     "9.1", "9.2", "9.6", "9.7", "9.13", "9.14"}
)  # fmt: skip
"""Points the map places approximately (cheeks, nostril borders, jaw corners, outer lids)."""


RIM_POINTS: dict[str, str] = {
    **{f"2.{i}": "mouth" for i in range(2, 10)},
    **{k: "left eye" for k in ("3.1", "3.3", "3.7", "3.11")},
    **{k: "right eye" for k in ("3.2", "3.4", "3.8", "3.12")},
}
"""Points on the rim of an aperture: on an open mouth or eye they go to the rim's nearest
vertex (the landmark itself lies over the hole)."""


CREASES = frozenset({"3.7", "3.8", "3.11", "3.12", "9.15"})
"""Points defined by a fold of the surface: the eye corners (where the lids meet, in the
canthus) and the subnasale (where the columella meets the upper lip). A landmark cast from the
front lands on the lid or the nose in front of the fold; the point is the most recessed vertex
near it. The mouth corners are defined by the lips' lateral end, not by depth, and keep their
landmark's vertex (docs/FDP.md, "Automatic tagging")."""
CREASE_RADIUS = 0.04
"""How far across the view (× the eye distance) a crease point may lie from its landmark."""
CREASE_DEPTH = 0.06
"""How far behind its landmark's surface point (× the eye distance) a crease point may lie."""


def base_confidence(fp: FeaturePoint) -> float:
    """What the landmark map is worth for ``fp`` before any view is seen."""
    if is_precise(fp):
        return 1.0
    return 0.6 if fp.label in APPROXIMATE else 0.85


@dataclass
class Placed:
    """Feature point -> vertex and -> confidence, and notes on what was adjusted."""

    vertices: dict[FeaturePoint, int]
    confidence: dict[FeaturePoint, float]
    notes: list[str] = field(default_factory=list)


def place_points(
    mesh: Mesh, face: NDArray[np.bool_], fused: Fused, frame: NDArray[np.float64], iod: float
) -> Placed:
    """Put every mapped feature point (pupils aside) on a vertex of ``face`` (V,) bool."""
    from scipy.spatial import cKDTree

    candidates = np.flatnonzero(face & _used(mesh))
    tree = cKDTree(mesh.vertices[candidates])
    marks = {fp: lm for fp, lm in feature_landmarks().items() if fp not in PUPILS}
    confidence = {
        fp: round(
            base_confidence(fp)
            * float(np.exp(-fused.spread[lm] / SPREAD_SCALE))
            * (1.0 - 0.3 * float(fused.snapped[lm])),
            3,
        )
        for fp, lm in marks.items()
    }
    wanted = {fp: fused.points[lm] for fp, lm in marks.items()}
    notes: list[str] = []
    front = snapped_frame(frame)[0][2]
    for label, lm in (("9.3", 4), ("2.10", 199)):
        fp = FeaturePoint.parse(label)
        if fp in wanted:
            wanted[fp] = _front_most(mesh.vertices[candidates], fused.points[lm], front, 0.2 * iod)
    axes = snapped_frame(frame)[0]
    for fp in wanted:
        if fp.label in CREASES:
            wanted[fp] = _recessed(mesh.vertices[candidates], wanted[fp], axes, iod)
    loops = open_loops(mesh, face, fused.points, iod)
    for fp in wanted:
        aperture = RIM_POINTS.get(fp.label)
        if aperture in loops:
            rim = loops[aperture]
            wanted[fp] = mesh.vertices[
                rim[np.argmin(np.linalg.norm(mesh.vertices[rim] - wanted[fp], axis=1))]
            ]
    taken: dict[int, FeaturePoint] = {}
    vertices: dict[FeaturePoint, int] = {}
    for fp in sorted(wanted, key=lambda f: -confidence[f]):
        k = min(8, len(candidates))
        _, idx = tree.query(wanted[fp], k=k)
        for i in np.atleast_1d(idx).tolist():
            vertex = int(candidates[i])
            if vertex not in taken:
                break
        else:
            notes.append(f"FP {fp}: no free vertex near its landmark; left out")
            continue
        taken[vertex] = fp
        vertices[fp] = vertex
    return Placed(dict(sorted(vertices.items())), dict(sorted(confidence.items())), notes)


def _used(mesh: Mesh) -> NDArray[np.bool_]:
    used = np.zeros(mesh.vertex_count, dtype=bool)
    used[mesh.used_vertices()] = True
    return used


def _recessed(
    points: NDArray[np.float64],
    near: NDArray[np.float64],
    axes: NDArray[np.float64],
    iod: float,
) -> NDArray[np.float64]:
    """The most recessed of (K, 3) ``points`` (furthest back along the face's front axis, the
    third row of ``axes``) within :data:`CREASE_RADIUS` of ``near`` across the view and
    :data:`CREASE_DEPTH` behind it; ``near`` when none is."""
    rel = (points - near) @ axes.T
    across = np.hypot(rel[:, 0], rel[:, 1])
    close = (across < CREASE_RADIUS * iod) & (rel[:, 2] > -CREASE_DEPTH * iod)
    if not close.any():
        return near
    depth = rel[close, 2]
    return np.asarray(points[close][np.argmin(depth)], dtype=np.float64)


def _front_most(
    points: NDArray[np.float64],
    near: NDArray[np.float64],
    front: NDArray[np.float64],
    radius: float,
) -> NDArray[np.float64]:
    """The point of (K, 3) ``points`` within ``radius`` of ``near`` that lies furthest along
    ``front``; ``near`` itself when none is that close."""
    close = np.linalg.norm(points - near, axis=1) < radius
    if not close.any():
        return near
    pool = points[close]
    return np.asarray(pool[np.argmax(pool @ front)], dtype=np.float64)
