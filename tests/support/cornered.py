"""A face whose file carries vertices no triangle uses, far from it: the eight corners of a box
``FAR`` times the face's size around it, appended after the face's own vertices (the Greta
head carries its bounding-box corners so). Framing every vertex shrinks such a face to a dot;
framing the vertices the triangles use shows it as the face alone is shown."""

from __future__ import annotations

from dataclasses import dataclass
from itertools import product
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from server.core.demo.face import demo_fdp, demo_mesh
from server.core.fdp.model import save_fdp
from server.core.mesh import Mesh, write_obj

FAR = 6.0
"""Half-size of the corners' box, in multiples of the face's largest extent."""


def with_far_corners(vertices: NDArray[np.floating]) -> NDArray[np.float64]:
    """(V, 3) vertices -> (V + 8, 3): the same, then the eight far corners, mesh units."""
    base = np.asarray(vertices, dtype=np.float64)
    lo, hi = base.min(axis=0), base.max(axis=0)
    centre, size = (lo + hi) / 2.0, float((hi - lo).max())
    corners = np.array(list(product((-1.0, 1.0), repeat=3))) * FAR * size + centre
    return np.vstack([base, corners])


@dataclass(frozen=True)
class CorneredFace:
    """The OBJ and FDP of the demo face with far unused corners (mesh id: the OBJ's stem)."""

    obj: Path
    fdp: Path


def write_cornered_demo(folder: Path, name: str = "cornered") -> CorneredFace:
    """Write the demo face plus its far corners as ``<name>.obj`` and ``<name>.fdp.json`` (the
    demo FDP: the face's own vertices keep their indices)."""
    base = demo_mesh()
    mesh = Mesh(with_far_corners(base.vertices), base.faces)
    obj = folder / f"{name}.obj"
    write_obj(mesh, obj)
    fdp = folder / f"{name}.fdp.json"
    save_fdp(demo_fdp(base), fdp)
    return CorneredFace(obj, fdp)
