"""Closed mouths and eyes: find the faces that join the lips or the lids, and open them.

Scans and sculpts often have the mouth or the eyes closed by faces across the opening, which
the jaw then stretches (docs/FDP.md, "Closed mouth and eyes"). The tagged contours say where
the opening is: the inner lip ring and the eye rings of Face Mesh (the same rings that open the
demo face, :mod:`server.core.demo.face`). Each ring's landmarks are put on their nearest face
vertices and joined by shortest edge paths into a closed vertex ring; the faces with all three
corners on that ring are the ones across the opening (:meth:`Mesh.aperture_faces`, the demo
face's rule). When removing them leaves the aperture open, the opened copy is kept.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from server.core.fdp.auto.landmarks import APERTURE_RINGS
from server.core.mesh import Mesh


def vertex_ring(
    mesh: Mesh,
    face: NDArray[np.bool_],
    points: NDArray[np.float64],
    ring: tuple[int, ...],
    graph: object | None = None,
) -> NDArray[np.int64]:
    """(K,) the closed vertex ring through the face vertices nearest the ring's landmarks."""
    from scipy.sparse.csgraph import dijkstra
    from scipy.spatial import cKDTree

    candidates = np.flatnonzero(face)
    _, idx = cKDTree(mesh.vertices[candidates]).query(points[list(ring)])
    stops = [int(candidates[i]) for i in np.atleast_1d(idx)]
    graph = mesh.edge_graph() if graph is None else graph
    path: list[int] = []
    for a, b in zip(stops, stops[1:] + stops[:1], strict=True):
        if a == b:
            continue
        # Bounded: a leg between neighbouring contour landmarks is short.
        reach = 4.0 * float(np.linalg.norm(mesh.vertices[a] - mesh.vertices[b])) + 1e-9
        dist, pred = dijkstra(
            graph, directed=False, indices=a, return_predecessors=True, limit=reach
        )
        if not np.isfinite(dist[b]):
            continue
        step, leg = b, [b]
        while step != a:
            step = int(pred[step])
            leg.append(step)
        path.extend(list(reversed(leg))[:-1])  # a .. (not b: the next leg starts there)
    return np.asarray(list(dict.fromkeys(path)), dtype=np.int64)


def closing_faces(
    mesh: Mesh,
    face: NDArray[np.bool_],
    points: NDArray[np.float64],
    which: list[str],
    graph: object | None = None,
) -> dict[str, NDArray[np.int64]]:
    """Aperture name ("mouth", "left eye", "right eye") -> indices of the faces across it
    (``graph``: the mesh's :meth:`~server.core.mesh.Mesh.edge_graph`, when already built)."""
    graph = mesh.edge_graph() if graph is None else graph
    out: dict[str, NDArray[np.int64]] = {}
    for name in which:
        contour = points[list(APERTURE_RINGS[name])]
        ring = vertex_ring(mesh, face, points, APERTURE_RINGS[name], graph)
        faces = np.union1d(mesh.aperture_faces([ring]), _faces_on_contour(mesh, ring, contour))
        if faces.size:
            out[name] = faces.astype(np.int64)
    return out


def _faces_on_contour(
    mesh: Mesh, ring: NDArray[np.int64], contour: NDArray[np.float64]
) -> NDArray[np.int64]:
    """Faces whose three corners all lie within half an edge of the landmark ``contour``
    (K, 3), a closed polyline: the thin faces across a shut opening, when the landmarks fall
    between vertices and the vertex ring misses some of them."""
    if len(ring) < 3:
        return np.zeros(0, dtype=np.int64)
    around = mesh.vertices[ring]
    tolerance = 0.5 * float(np.median(np.linalg.norm(around - np.roll(around, 1, axis=0), axis=1)))
    a, b = contour, np.roll(contour, -1, axis=0)
    v = mesh.vertices
    near = np.zeros(mesh.vertex_count, dtype=bool)
    lo, hi = contour.min(axis=0) - tolerance, contour.max(axis=0) + tolerance
    box = np.flatnonzero(((v >= lo) & (v <= hi)).all(axis=1))
    if box.size:
        p = v[box][:, None, :]
        ab = (b - a)[None]
        t = np.clip(((p - a[None]) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0, 1)
        dist = np.linalg.norm(p - (a[None] + t[..., None] * ab), axis=2).min(axis=1)
        near[box[dist < tolerance]] = True
    return np.flatnonzero(near[mesh.faces].all(axis=1)).astype(np.int64)


LOOP_REACH = 0.35
"""An aperture is open when a boundary loop of the mesh has its centre within this many eye
distances of the centre of the aperture's tagged contour."""


def open_loops(
    mesh: Mesh, face: NDArray[np.bool_], points: NDArray[np.float64], iod: float
) -> dict[str, NDArray[np.int64]]:
    """Aperture name -> the boundary loop (vertex indices) that already opens it."""
    loops = [loop for loop in mesh.boundary_loops() if len(loop) >= 4 and face[loop].all()]
    out: dict[str, NDArray[np.int64]] = {}
    for name, ring in APERTURE_RINGS.items():
        centre = points[list(ring)].mean(axis=0)
        best: tuple[float, NDArray[np.int64]] | None = None
        for loop in loops:
            dist = float(np.linalg.norm(mesh.vertices[loop].mean(axis=0) - centre))
            extent = float(np.ptp(mesh.vertices[loop], axis=0).max())
            if dist < LOOP_REACH * iod and extent < 2.0 * iod and (best is None or dist < best[0]):
                best = (dist, loop)
        if best is not None:
            out[name] = best[1]
    return out
