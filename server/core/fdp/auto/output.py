"""What ``fdp auto`` writes: the ``facecast-fdp/1`` FDP and, when needed, a corrected mesh copy.

:func:`auto_fdp` turns an :class:`~server.core.fdp.auto.pipeline.AutoResult` into a
:class:`~server.core.fdp.raw.RawFdp` (every point with its confidence; pupils on eyeballs or
kept off the mesh; eyeballs as rigid parts, or ``"eyeballs": "none"``; the jaw links; the head
pivot) and decides whether the mesh needs a copy:

* **opened**: the mouth or an eye is closed (the lint's ``closed`` rule) and the faces across
  it were found from the tagged contour (:mod:`server.core.fdp.auto.apertures`);
* **turned**: the face does not look along the MPEG-4 axes (+x its left, +y up, +z out of the
  face): FAPs move points along the mesh axes, so the copy is turned into them. The vertex
  order never changes, so the FDP fits the copy and the original alike.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.feature_points import FeaturePoint
from server.core.fdp.auto.apertures import closing_faces, open_loops
from server.core.fdp.auto.eyes import PUPIL_OF, find_eyeballs
from server.core.fdp.auto.orient import snapped_frame
from server.core.fdp.auto.pipeline import AutoResult
from server.core.fdp.facecast_json import FORMAT_ID
from server.core.fdp.raw import FdpLink, RawFdp, RawPoint, RawRigidPart
from server.core.mesh import Mesh

TOOL = "facecast fdp auto (MediaPipe Face Mesh 0.10.21 on numpy renders)"
JAW_FOLLOWERS = {"2.10": (1.0, 0.0, 1.0)}
"""2.10 moves with the jaw sideways and forward only: FAP 18 drives it along y (docs/FDP.md)."""
HINGE_BEHIND_JAW_CORNER = 0.28
"""The jaw hinge lies this far (× the eye distance) behind the jaw-angle points 2.13/2.14:
the demo face's hinge (docs/FDP.md, "Links")."""


@dataclass
class AutoOutput:
    """The FDP, the mesh copy to write beside it (None: the original will do) and notes."""

    raw: RawFdp
    mesh: Mesh | None
    notes: list[str] = field(default_factory=list)
    opened: dict[str, int] = field(default_factory=dict)
    """Aperture -> faces removed to open it."""


def auto_fdp(mesh: Mesh, result: AutoResult, mesh_name: str) -> AutoOutput:
    """The FDP of ``result`` on ``mesh`` (``mesh_name``: the file it is for) and its copy."""
    frame, turned = snapped_frame(result.frame)
    front = frame[2]
    eyes = find_eyeballs(
        mesh, result.face_vertices, result.landmark_points, front, result.eye_distance
    )
    raw = RawFdp(source="fdp auto", format=FORMAT_ID, mesh=mesh_name)
    for fp, vertex in result.points.items():
        raw.points.append(RawPoint(fp=fp, vertex=vertex, confidence=result.confidence[fp]))
    for eye in eyes:
        raw.points.append(RawPoint(fp=PUPIL_OF[eye.name], vertex=eye.pupil, confidence=0.8))
        pivot = (float(eye.pivot[0]), float(eye.pivot[1]), float(eye.pivot[2]))
        raw.rigid_parts.append(
            RawRigidPart(name=eye.name, vertices=eye.vertices.tolist(), pivot=pivot)
        )
    on_eyes = {PUPIL_OF[e.name] for e in eyes}
    for fp, pos in result.pupils.items():
        if fp not in on_eyes:
            xyz = (float(pos[0]), float(pos[1]), float(pos[2]))
            raw.points.append(RawPoint(fp=fp, position=xyz, snap=False))
    raw.links = _jaw_links(mesh, result, front)
    notes = list(result.notes)
    notes.append(
        f"eyeballs: {', '.join(e.name for e in eyes)} (rigid parts: the gaze FAPs turn them)"
        if eyes
        else "no eyeballs found: the pupils 3.5/3.6 are kept off the mesh and the gaze FAPs "
        "23-28 do nothing"
    )
    opened_mesh, opened = _opened(mesh, result, raw)
    copy = opened_mesh
    turned = turned and not np.allclose(frame, np.eye(3))
    if turned:
        base = copy if copy is not None else mesh
        copy = _turned(base, frame)
        _turn_positions(raw, frame)
        notes.append(
            "the face did not look along +z with +y up: the mesh copy is turned into the "
            "MPEG-4 axes (+x the face's left, +y up, +z out of the face)"
        )
    for name, count in opened.items():
        notes.append(
            f"the {name} was closed: {count} faces across it removed in the mesh copy"
            if count
            else f"the {name} is closed and the faces across it could not be told from the lips "
            "or lids: open it in a modelling tool (delete the faces joining the upper and lower "
            "contour), or the jaw will stretch them"
        )
    opened = {name: count for name, count in opened.items() if count}
    raw.auto = _auto_record(result, eyes, opened, turned)
    raw.comment = "Tagged by " + TOOL + ". " + "; ".join(notes) + "."
    return AutoOutput(raw, copy, notes, opened)


def _jaw_links(
    mesh: Mesh, result: AutoResult, front: NDArray[np.float64]
) -> dict[FeaturePoint, FdpLink]:
    """The chin and jaw-corner points follow 2.1 as one bone (docs/FDP.md, "Links")."""
    pts = {fp.label: mesh.vertices[v] @ front for fp, v in result.points.items()}
    needed = ("2.1", "2.13", "2.14")
    if not all(k in pts for k in needed):
        return {}
    hinge = (pts["2.13"] + pts["2.14"]) / 2.0 - HINGE_BEHIND_JAW_CORNER * result.eye_distance
    span = pts["2.1"] - hinge
    if span <= 0:
        return {}
    links: dict[FeaturePoint, FdpLink] = {}
    for label in ("2.10", "2.11", "2.12", "2.13", "2.14"):
        if label not in pts:
            continue
        ratio = round(float(np.clip((pts[label] - hinge) / span, 0.0, 1.0)), 2)
        factor = JAW_FOLLOWERS.get(label, (ratio, ratio, 1.0))
        links[FeaturePoint.parse(label)] = FdpLink(FeaturePoint(2, 1), factor)
    return links


def _opened(mesh: Mesh, result: AutoResult, raw: RawFdp) -> tuple[Mesh | None, dict[str, int]]:
    """The mesh with its closed apertures opened (None when none was closed or found)."""
    from server.core.fdp.check import check_resolved
    from server.core.fdp.model import resolve_fdp

    fdp = resolve_fdp(raw, mesh, strict=False)
    closed = [f.message for f in check_resolved(mesh, fdp) if f.code == "closed"]
    already = open_loops(mesh, result.face_vertices, result.landmark_points, result.eye_distance)
    which = [
        n
        for n in ("mouth", "left eye", "right eye")
        if n not in already and any(f"the {n}" in m for m in closed)
    ]
    if not which:
        return None, {}
    found = closing_faces(mesh, result.face_vertices, result.landmark_points, which)
    if not found:
        return None, {name: 0 for name in which}
    drop = np.unique(np.concatenate(list(found.values())))
    opened = mesh.without_faces(drop)
    # Faces across an opening touch only its rim: a vertex left without faces means the
    # removal cut into the lips or lids; refuse it rather than hand back a damaged face.
    if len(opened.used_vertices()) < len(mesh.used_vertices()):
        return None, {name: 0 for name in which}
    return opened, {name: len(faces) for name, faces in found.items()}


def _turned(mesh: Mesh, frame: NDArray[np.float64]) -> Mesh:
    """``mesh`` turned so that the face's axes (rows of ``frame``) become x, y, z."""
    return Mesh(
        vertices=mesh.vertices @ frame.T,
        faces=mesh.faces.copy(),
        uvs=None if mesh.uvs is None else mesh.uvs.copy(),
        submeshes={k: v.copy() for k, v in mesh.submeshes.items()},
        source=mesh.source,
        corner_uvs=None if mesh.corner_uvs is None else mesh.corner_uvs.copy(),
        texture=mesh.texture,
    )


def _turn_positions(raw: RawFdp, frame: NDArray[np.float64]) -> None:
    """The FDP's positions (off-mesh pupils, pivots) turned with the mesh copy."""

    def turn(p: tuple[float, float, float]) -> tuple[float, float, float]:
        x, y, z = (frame @ np.asarray(p, dtype=np.float64)).tolist()
        return (x, y, z)

    for point in raw.points:
        if point.position is not None:
            point.position = turn(point.position)
    for part in raw.rigid_parts:
        if part.pivot is not None:
            part.pivot = turn(part.pivot)


def _auto_record(
    result: AutoResult, eyes: list[Any], opened: dict[str, int], turned: bool
) -> dict[str, Any]:
    return {
        "tool": TOOL,
        "views": result.views,
        "symmetric": result.symmetric,
        "eyeballs": [e.name for e in eyes] or "none",
        "opened": sorted(opened) or "none",
        "turned": turned,
        "low_confidence": sorted(
            (fp.label for fp, c in result.confidence.items() if c < 0.5),
            key=lambda s: FeaturePoint.parse(s),
        ),
    }
