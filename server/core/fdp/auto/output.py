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
from server.core.fdp.auto.cut import cut_open, lip_line
from server.core.fdp.auto.eyes import PUPIL_OF, find_eyeballs
from server.core.fdp.auto.orient import snapped_frame
from server.core.fdp.auto.pipeline import AutoResult
from server.core.fdp.facecast_json import FORMAT_ID
from server.core.fdp.raw import FdpLink, RawFdp, RawPoint, RawRigidPart
from server.core.mesh import Mesh

TOOL = "facecast fdp auto (MediaPipe Face Mesh 0.10.21 on numpy renders)"
JAW_FOLLOWERS = {"2.10": (1.0, 0.0, 1.0)}
"""2.10 moves with the jaw sideways and forward only: FAP 18 drives it along y (docs/FDP.md)."""
INNER_LIP_SIDES = {
    "2.2": "upper", "2.6": "upper", "2.7": "upper", "2.3": "lower", "2.8": "lower", "2.9": "lower",
}  # fmt: skip
"""The inner-lip points and the lip they belong to (the corners 2.4/2.5 join both)."""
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
    opening = _opened(mesh, result, raw)
    if opening.cut:
        _inner_lips_on_the_cut(raw, result, mesh, opening.cut)
    copy = opening.mesh
    turned = turned and not np.allclose(frame, np.eye(3))
    if turned:
        base = copy if copy is not None else mesh
        copy = _turned(base, frame)
        _turn_positions(raw, frame)
        notes.append(
            "the face did not look along +z with +y up: the mesh copy is turned into the "
            "MPEG-4 axes (+x the face's left, +y up, +z out of the face)"
        )
    for name, count in opening.removed.items():
        notes.append(f"the {name} was closed: {count} faces across it removed in the mesh copy")
    if opening.cut:
        notes.append(
            f"the mouth was closed, its lips one surface: cut open along the lip line in the "
            f"mesh copy ({len(opening.cut)} vertices there doubled, appended after the others)"
        )
    for name in opening.failed:
        notes.append(
            f"the {name} is closed and the faces across it could not be told from the lips "
            "or lids: open it in a modelling tool (delete the faces joining the upper and lower "
            "contour), or the jaw will stretch them"
        )
    opened = dict(opening.removed)
    if opening.cut:
        opened["mouth"] = len(opening.cut)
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


@dataclass
class Opening:
    """How the closed apertures were opened: the mesh copy (None: none was), faces removed per
    aperture, and the lip line's vertex -> copy when the mouth was cut open instead."""

    mesh: Mesh | None = None
    removed: dict[str, int] = field(default_factory=dict)
    cut: dict[int, int] = field(default_factory=dict)
    failed: list[str] = field(default_factory=list)


def _opened(mesh: Mesh, result: AutoResult, raw: RawFdp) -> Opening:
    """Each closed aperture opened: its faces removed when that leaves every vertex with faces
    (a mouth or eye closed by faces across it); a mouth whose lips are one surface is cut open
    along the lip line instead (:mod:`server.core.fdp.auto.cut`)."""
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
    out = Opening()
    if not which:
        return out
    graph = mesh.edge_graph()
    found = closing_faces(mesh, result.face_vertices, result.landmark_points, which, graph)
    drop = [faces for name, faces in found.items() if not _orphans(mesh, faces) and name in which]
    out.removed = {n: len(f) for n, f in found.items() if not _orphans(mesh, f)}
    if drop:
        out.mesh = mesh.without_faces(np.unique(np.concatenate(drop)))
    if "mouth" in which and "mouth" not in out.removed:
        base = out.mesh if out.mesh is not None else mesh
        line = lip_line(base, result.face_vertices, result.landmark_points, graph)
        done = None if line is None else cut_open(base, line, snapped_frame(result.frame)[0][1])
        if done is not None:
            out.mesh, out.cut = done
    out.failed = [n for n in which if n not in out.removed and not (n == "mouth" and out.cut)]
    return out


def _orphans(mesh: Mesh, faces: NDArray[np.int64]) -> bool:
    """Whether removing ``faces`` leaves a vertex without faces: the removal cut into the lips
    or lids (faces across an opening touch only its rim)."""
    keep = np.ones(mesh.face_count, dtype=bool)
    keep[faces] = False
    before = np.bincount(mesh.faces.ravel(), minlength=mesh.vertex_count) > 0
    after = np.bincount(mesh.faces[keep].ravel(), minlength=mesh.vertex_count) > 0
    return bool((before & ~after).any())


def _inner_lips_on_the_cut(
    raw: RawFdp, result: AutoResult, mesh: Mesh, cut: dict[int, int]
) -> None:
    """The inner-lip points of a cut mouth: the upper ones on the lip line's vertices nearest
    their landmarks, the lower ones on those vertices' copies (the lower lip's side)."""
    from server.core.fdp.auto.landmarks import feature_landmarks

    line = np.asarray(list(cut), dtype=np.int64)
    marks = feature_landmarks()
    taken = {p.vertex for p in raw.points if p.fp.label not in INNER_LIP_SIDES}
    for point in raw.points:
        side = INNER_LIP_SIDES.get(point.fp.label)
        if side is None or point.vertex is None:
            continue
        at = result.landmark_points[marks[point.fp]]
        vertex = int(line[np.argmin(np.linalg.norm(mesh.vertices[line] - at, axis=1))])
        target = cut[vertex] if side == "lower" else vertex
        if target not in taken:
            point.vertex = target
            taken.add(target)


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
