"""A small synthetic face with rigid eyeballs and teeth, for rotation and compact-viewer tests."""

from __future__ import annotations

import numpy as np

from protocol.faps import Fapu
from protocol.feature_points import FeaturePoint
from server.core.face import Face
from server.core.fdp.model import Fdp, FdpPoint, RigidPart
from server.core.mesh import Mesh
from tests.support.meshes import slit_grid

AU = 1e-5


def _octahedron(centre: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    v = centre + r * np.array(
        [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=float
    )
    f = np.array(
        [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
    )
    return v, f


def synthetic_face(*, eyes: bool = True) -> Face:
    """The slit grid as skin (FP labels from 2.1 on), plus two eyeballs and lower teeth."""
    g = slit_grid(bump=2.0)
    verts, faces = [g.vertices], [g.triangles]
    n = g.vertices.shape[0]
    parts: list[RigidPart] = []
    names = ["left_eye", "right_eye", "lower_teeth"] if eyes else ["lower_teeth"]
    centres = {
        "left_eye": [3.0, 13.0, 1.0],
        "right_eye": [-3.0, 13.0, 1.0],
        "lower_teeth": [0, 6, -1.0],
    }
    for name in names:
        v, f = _octahedron(np.array(centres[name]), 0.8)
        verts.append(v)
        faces.append(f + n)
        parts.append(RigidPart(name, np.arange(n, n + 6), np.array(centres[name])))
        n += 6
    mesh = Mesh(np.concatenate(verts), np.concatenate(faces), source="synthetic.obj")
    labels = [FeaturePoint(2, 1), *[FeaturePoint(4, i) for i in range(1, 7)]]
    labels += [FeaturePoint(8, i) for i in range(1, 11)] + [
        FeaturePoint(9, i) for i in range(1, 16)
    ]
    points = {lab: FdpPoint(lab, int(v)) for lab, v in zip(labels, g.fps, strict=False)}
    fapu0 = {u: 100.0 for u in (Fapu.IRISD, Fapu.ES, Fapu.ENS, Fapu.MNS, Fapu.MW)}
    fdp = Fdp(points=points, fapu0=fapu0, rigid_parts=parts, head_pivot=np.array([0.0, 2.0, -5.0]))
    return Face.from_parts(mesh, fdp)
