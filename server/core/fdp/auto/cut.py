"""A fused mouth, cut open along the lip line.

A scan of closed lips is one surface: the upper and lower lip share the vertices of the line
where they meet, and no face lies across an opening, so there is none to delete
(:mod:`server.core.fdp.auto.apertures` finds that removing faces would cut into the lips). The
mouth is opened by cutting instead: the lip line is the surface path from one inner mouth
corner to the other through the upper inner-lip landmarks (:func:`lip_line`); every vertex on
it but the corners gets a copy, appended after the mesh's vertices (the order of those never
changes, so an FDP's indices stay valid), and the faces below the line take the copies
(:func:`cut_open`). The two lips then share only the corners, as an open mouth's do, and the
lower lip moves with the jaw while the upper lip stays (docs/FDP.md, "Automatic tagging").
"""

from __future__ import annotations

import itertools

import numpy as np
from numpy.typing import NDArray

from server.core.mesh import Mesh

UPPER_INNER_LIP = (78, 191, 80, 81, 82, 13, 312, 311, 310, 415, 308)
"""Face Mesh landmarks from one inner mouth corner (78) over the upper inner lip to the other
(308): the line a closed mouth is cut along."""


def lip_line(
    mesh: Mesh, face: NDArray[np.bool_], points: NDArray[np.float64], graph: object
) -> NDArray[np.int64] | None:
    """(K,) the vertex path from corner to corner through the face vertices nearest the upper
    inner-lip landmarks (``points`` (478, 3)), along ``graph`` (:meth:`Mesh.edge_graph`); None
    when a leg cannot be walked or the path is too short to cut."""
    from scipy.sparse.csgraph import dijkstra
    from scipy.spatial import cKDTree

    candidates = np.flatnonzero(face)
    _, idx = cKDTree(mesh.vertices[candidates]).query(points[list(UPPER_INNER_LIP)])
    stops = [int(candidates[i]) for i in np.atleast_1d(idx)]
    stops = [v for n, v in enumerate(stops) if n == 0 or v != stops[n - 1]]
    path: list[int] = [stops[0]]
    for a, b in itertools.pairwise(stops):
        reach = 4.0 * float(np.linalg.norm(mesh.vertices[a] - mesh.vertices[b])) + 1e-9
        dist, pred = dijkstra(
            graph, directed=False, indices=a, return_predecessors=True, limit=reach
        )
        if not np.isfinite(dist[b]):
            return None
        leg = [b]
        while leg[-1] != a:
            leg.append(int(pred[leg[-1]]))
        path.extend(reversed(leg[:-1]))
    if len(set(path)) != len(path) or len(path) < 3:
        return None  # a path that doubles back is no lip line
    return np.asarray(path, dtype=np.int64)


def cut_open(
    mesh: Mesh, line: NDArray[np.int64], up: NDArray[np.float64]
) -> tuple[Mesh, dict[int, int]] | None:
    """``mesh`` cut along ``line`` (a vertex path; its ends stay joined): each inner vertex of
    the line gets a copy that the faces below the line (along ``up``, (3,)) use instead.
    Returns the cut copy and vertex -> its copy, or None when a line vertex does not have
    exactly two sides (a line along a boundary, or a non-manifold fan)."""
    faces = mesh.faces.copy()
    along = {
        (min(a, b), max(a, b)) for a, b in zip(line[:-1].tolist(), line[1:].tolist(), strict=True)
    }
    touching = np.flatnonzero(np.isin(faces, line[1:-1]).any(axis=1))
    copies: dict[int, int] = {}
    for v in line[1:-1].tolist():
        fan = touching[(mesh.faces[touching] == v).any(axis=1)]
        sides = _sides(mesh.faces[fan], v, along)
        if len(sides) != 2:
            return None
        height = [float(mesh.vertices[mesh.faces[fan[s]]].mean(axis=(0, 1)) @ up) for s in sides]
        lower = fan[sides[int(np.argmin(height))]]
        copy = mesh.vertex_count + len(copies)
        faces[lower] = np.where(faces[lower] == v, copy, faces[lower])
        copies[v] = copy
    originals = np.asarray(list(copies), dtype=np.int64)
    return (
        Mesh(
            vertices=np.concatenate([mesh.vertices, mesh.vertices[originals]]),
            faces=faces,
            uvs=None if mesh.uvs is None else np.concatenate([mesh.uvs, mesh.uvs[originals]]),
            submeshes={k: _with_copies(idx, copies) for k, idx in mesh.submeshes.items()},
            source=mesh.source,
            corner_uvs=None if mesh.corner_uvs is None else mesh.corner_uvs.copy(),
            texture=mesh.texture,
        ),
        copies,
    )


def _sides(fan: NDArray[np.int64], v: int, along: set[tuple[int, int]]) -> list[NDArray[np.int64]]:
    """The faces of ``fan`` (N, 3) around vertex ``v``, grouped into the sectors that the
    line's edges (``along``) separate: faces sharing another edge at ``v`` are one side."""
    parent = list(range(len(fan)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    first: dict[int, int] = {}
    for i, tri in enumerate(fan.tolist()):
        for w in tri:
            if w == v or (min(v, w), max(v, w)) in along:
                continue
            if w in first:
                parent[root(i)] = root(first[w])
            else:
                first[w] = i
    groups: dict[int, list[int]] = {}
    for i in range(len(fan)):
        groups.setdefault(root(i), []).append(i)
    return [np.asarray(g, dtype=np.int64) for g in groups.values()]


def _with_copies(part: NDArray[np.int64], copies: dict[int, int]) -> NDArray[np.int64]:
    extra = [copies[v] for v in part.tolist() if v in copies]
    return part if not extra else np.concatenate([part, np.asarray(extra, dtype=np.int64)])
