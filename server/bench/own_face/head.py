"""The head ``bench own-face`` uploads: a textured scan subdivided to about 100k vertices.

The menpo3d "james" scan (:func:`server.bench.fdp_auto.heads.james`: fetched from PyPI, pinned
by sha256) split 1 → 4 until it has about ``target`` vertices, its UVs per corner split with
it, so it keeps its texture and seams; written as OBJ + mtl + JPEG, as a user would drop it.
Without the fetch, the canonical face subdivided (no texture) stands in.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from server.core.mesh import Mesh, write_obj


def split_once(mesh: Mesh) -> Mesh:
    """Every triangle split into four at its edge midpoints (one new vertex per edge, appended:
    the old vertices keep their indices); corner UVs are split likewise."""
    f = mesh.faces
    edges = np.sort(np.stack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=1), axis=2)
    unique, inverse = np.unique(edges.reshape(-1, 2), axis=0, return_inverse=True)
    mid = (mesh.vertex_count + inverse).reshape(-1, 3)  # (F, 3): midpoints of ab, bc, ca
    vertices = np.concatenate([mesh.vertices, mesh.vertices[unique].mean(axis=1)])
    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    ab, bc, ca = mid[:, 0], mid[:, 1], mid[:, 2]
    faces = np.concatenate(
        [np.stack(t, axis=1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))]
    )
    corners = None
    if mesh.corner_uvs is not None:
        ua, ub, uc = mesh.corner_uvs[:, 0], mesh.corner_uvs[:, 1], mesh.corner_uvs[:, 2]
        uab, ubc, uca = (ua + ub) / 2, (ub + uc) / 2, (uc + ua) / 2
        corners = np.concatenate(
            [
                np.stack(t, axis=1)
                for t in ((ua, uab, uca), (uab, ub, ubc), (uca, ubc, uc), (uab, ubc, uca))
            ]
        )
    return Mesh(vertices, faces, source=mesh.source, corner_uvs=corners, texture=mesh.texture)


def subdivided_head(mesh: Mesh, target: int) -> Mesh:
    """``mesh`` split until it has about ``target`` vertices (at least 90 % of it: each split
    about quadruples the count)."""
    while mesh.vertex_count < 0.9 * target:
        mesh = split_once(mesh)
    return mesh


def write_head(mesh: Mesh, folder: Path, name: str = "head") -> list[Path]:
    """The files a user drops: ``<name>.obj`` and, with a texture, its ``.mtl`` and image."""
    folder.mkdir(parents=True, exist_ok=True)
    return write_obj(mesh, folder / f"{name}.obj", material=True)
