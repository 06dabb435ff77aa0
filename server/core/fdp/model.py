"""Feature point definitions (FDP) tied to a mesh: which vertex is which MPEG-4 feature point.

:func:`load_fdp` reads ``facecast-fdp/1`` JSON, Xface ``.fdp`` XML or old-Greta ``*_FDPs.txt``
(chosen by content, see :mod:`server.core.fdp.formats`) and resolves it against a :class:`Mesh`:
vertex ranges are checked, positions are snapped to the nearest vertex (the distance is kept),
and no two feature points may share a vertex. :func:`compute_fapu0` measures the FAPU0 distances
on the neutral face (docs/ALGORITHM.md §10.2); values given in the file win.

Axes: +x the face's own left, +y up, +z out of the face; all lengths in mesh units.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.faps import DISTANCE_FAPUS, Fapu
from protocol.feature_points import FeaturePoint
from server.core.fdp.facecast_json import FORMAT_ID, dump_json
from server.core.fdp.formats import parse_fdp_file
from server.core.fdp.raw import FdpLink, RawFdp, RawPoint, RawRigidPart, check_links, fdp_error
from server.core.mesh import Mesh
from server.errors import FdpError

log = logging.getLogger(__name__)

HEAD_PIVOT_FP = FeaturePoint(7, 1)
_XYZ = (True, True, True)


@dataclass
class FdpPoint:
    """A feature point attached to a mesh vertex.

    ``mask``: which axes (x, y, z) FAPs may move this point along (default all).
    ``snapped_distance``: for points given by position, the distance to the vertex they were
    snapped to (mesh units); None when the file named the vertex.
    ``given_position``: the (3,) float64 position written in the file for a snapped point.
    """

    fp: FeaturePoint
    vertex: int
    mask: tuple[bool, bool, bool] = _XYZ
    snapped_distance: float | None = None
    given_position: NDArray[np.float64] | None = None
    confidence: float | None = None
    """0-1 when an automatic tagger placed the point (``fdp auto``), None when given by hand."""


@dataclass
class RigidPart:
    """A part that moves rigidly (eyeballs rotate, teeth and tongue follow the jaw).

    ``name``: one of left_eye, right_eye, upper_teeth, lower_teeth, tongue.
    ``vertices``: (N,) int64 vertex indices. ``pivot``: (3,) float64 rotation centre, mesh units.
    """

    name: str
    vertices: NDArray[np.int64]
    pivot: NDArray[np.float64]


@dataclass
class Fdp:
    """Feature points, rigid parts and per-face overrides for one mesh.

    ``points``: feature points on vertices, in FeaturePoint order.
    ``fapu0``: FAPU0 values the file gives (mesh units); may be empty — see :func:`compute_fapu0`.
    ``head_pivot``: (3,) float64 centre of head rotation (FP 7.1), or None.
    ``viseme_profiles`` / ``expression_profiles``: id -> {FAP number (1-based): value}, overriding
    the built-in FAP 1/2 profiles for this face.
    ``reference_points``: feature points kept *off* the mesh (``"snap": false``), e.g. pupil
    centres of a face without eyeballs; (3,) float64 positions. Used for FAPU, never deformed.
    ``head_pivot_estimated``: the pivot was estimated (no 7.1 / head_pivot in the file).
    ``warnings``: what was skipped or guessed while loading (also logged).
    ``links``: follower -> :class:`FdpLink`: the follower also moves with its leader's
    FAP-driven displacement, scaled per axis (a rigid jaw: the chin points follow 2.1). Both
    points are in ``points``; no leader is itself a follower (checked here, FdpError).
    """

    points: dict[FeaturePoint, FdpPoint]
    fapu0: dict[Fapu, float] = field(default_factory=dict)
    rigid_parts: list[RigidPart] = field(default_factory=list)
    head_pivot: NDArray[np.float64] | None = None
    viseme_profiles: dict[int, dict[int, float]] = field(default_factory=dict)
    expression_profiles: dict[int, dict[int, float]] = field(default_factory=dict)
    source: str = "<memory>"
    reference_points: dict[FeaturePoint, NDArray[np.float64]] = field(default_factory=dict)
    head_pivot_estimated: bool = False
    warnings: list[str] = field(default_factory=list)
    mesh_name: str | None = None
    links: dict[FeaturePoint, FdpLink] = field(default_factory=dict)
    auto: dict[str, Any] | None = None
    """What ``fdp auto`` recorded (see :attr:`RawFdp.auto`)."""

    def __post_init__(self) -> None:
        self.points = dict(sorted(self.points.items()))
        self.links = dict(sorted(self.links.items()))
        self.check_links()

    def check_links(self) -> None:
        """FdpError naming the source and the point for a link that cannot be applied: a
        follower or leader that is not a feature point on the mesh, a self-link or a chain."""
        check_links(self.links, self.source)
        for follower, link in self.links.items():
            for role, key in (("following point", follower), ("leader", link.leader)):
                if key in self.points:
                    continue
                where = "is kept off the mesh" if key in self.reference_points else "is not defined"
                raise FdpError(
                    f"{self.source}: links.{follower}: the {role} {key} {where}, so nothing "
                    f"can move it; link two feature points that are on the mesh"
                )

    def vertex(self, label: str | FeaturePoint) -> int:
        """The vertex of a feature point; FdpError naming the point when it is not defined."""
        key = FeaturePoint.parse(label)
        if key not in self.points:
            raise FdpError(f"{self.source}: feature point {key} is not defined on the mesh")
        return self.points[key].vertex

    def position(
        self, label: str | FeaturePoint, vertices: NDArray[np.float64]
    ) -> NDArray[np.float64] | None:
        """(3,) position of a feature point on ``vertices`` (V, 3), or its off-mesh position."""
        key = FeaturePoint.parse(label)
        if key in self.points:
            return np.asarray(vertices[self.points[key].vertex], dtype=np.float64)
        if key in self.reference_points:
            return self.reference_points[key].astype(np.float64)
        return None

    def rigid_part(self, name: str) -> RigidPart | None:
        for part in self.rigid_parts:
            if part.name == name:
                return part
        return None


# -- resolution ------------------------------------------------------------------------------------


def resolve_fdp(raw: RawFdp, mesh: Mesh, *, strict: bool = True) -> Fdp:
    """Tie a parsed FDP to ``mesh``.

    Errors (always): a vertex out of range, an unknown submesh. With ``strict`` (the default,
    used to serve a face) two feature points on one vertex are an error; with ``strict=False``
    (used by the lint and the importers) the later one is dropped with a warning.
    """
    src = raw.source
    check_scale(raw, mesh)
    warnings = list(raw.warnings)
    if raw.mesh and Path(raw.mesh).name != Path(mesh.source).name:
        warnings.append(
            f"{src}: made for mesh {raw.mesh!r}, used with {Path(mesh.source).name!r}; "
            "check that the vertex order is the same"
        )
    points, references = _resolve_points(raw, mesh, strict, warnings)
    parts = [_resolve_part(rr, mesh, src) for rr in raw.rigid_parts]
    links = _resolve_links(raw, points, references, strict, warnings)
    head_pivot: NDArray[np.float64] | None = None
    if raw.head_pivot is not None:
        head_pivot = np.asarray(raw.head_pivot, dtype=np.float64)
    elif HEAD_PIVOT_FP in references:
        head_pivot = references[HEAD_PIVOT_FP].copy()
    elif HEAD_PIVOT_FP in points:
        head_pivot = mesh.vertices[points[HEAD_PIVOT_FP].vertex].copy()
    fdp = Fdp(
        points=points,
        fapu0=dict(raw.fapu0),
        rigid_parts=parts,
        head_pivot=head_pivot,
        viseme_profiles={k: dict(v) for k, v in raw.visemes.items()},
        expression_profiles={k: dict(v) for k, v in raw.expressions.items()},
        source=src,
        reference_points=references,
        warnings=warnings,
        mesh_name=raw.mesh,
        links=links,
        auto=None if raw.auto is None else dict(raw.auto),
    )
    if fdp.head_pivot is None:
        fdp.head_pivot = estimate_head_pivot(fdp, mesh)
        fdp.head_pivot_estimated = True
        warnings.append(
            f"{src}: no head pivot (7.1 / head_pivot) given; estimated at "
            f"{np.round(fdp.head_pivot, 3).tolist()} (see docs/FDP.md)"
        )
    for w in warnings:
        log.info("%s", w)
    return fdp


PLAUSIBLE_REACH = 10.0
"""How far from its mesh an FDP's positions and distances may reach, in mesh diagonals."""


def check_scale(raw: RawFdp, mesh: Mesh) -> None:
    """Refuse values that cannot belong to ``mesh``: FAPU0 distances longer than
    :data:`PLAUSIBLE_REACH` mesh diagonals, and positions (points, pivots) farther than that
    from the mesh's bounding box. Such a file was made for another mesh or another unit, and
    serving it would deform the face by absurd amounts on every frame."""
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    diagonal = float(np.linalg.norm(hi - lo)) or 1.0
    reach = PLAUSIBLE_REACH * diagonal
    fix = f"give values in the mesh's own units (its diagonal is {diagonal:.4g})"
    for unit, value in raw.fapu0.items():
        if value > reach:
            raise fdp_error(raw.source, f"fapu0.{unit.value}", f"{value:.4g} is absurd", fix)
    positions: list[tuple[str, tuple[float, float, float]]] = [
        (p.item or str(p.fp), p.position) for p in raw.points if p.position is not None
    ]
    positions += [(r.item or r.name, r.pivot) for r in raw.rigid_parts if r.pivot is not None]
    if raw.head_pivot is not None:
        positions.append(("head_pivot", raw.head_pivot))
    for item, xyz in positions:
        outside = np.maximum(lo - np.asarray(xyz), np.asarray(xyz) - hi).max()
        if outside > reach:
            raise fdp_error(raw.source, item, f"{list(xyz)} is far outside the mesh", fix)


def _resolve_points(
    raw: RawFdp, mesh: Mesh, strict: bool, warnings: list[str]
) -> tuple[dict[FeaturePoint, FdpPoint], dict[FeaturePoint, NDArray[np.float64]]]:
    """The points on vertices of ``mesh`` and the (3,) float64 positions kept off it.

    A point given twice or sharing a vertex with an earlier one is an error (``strict``) or is
    dropped with a warning appended to ``warnings``."""
    src = raw.source
    points: dict[FeaturePoint, FdpPoint] = {}
    references: dict[FeaturePoint, NDArray[np.float64]] = {}
    owner: dict[int, FeaturePoint] = {}
    used = np.zeros(mesh.vertex_count, dtype=bool)
    used[mesh.faces.ravel()] = True
    for rp in raw.points:
        if rp.fp in points or rp.fp in references:
            problem = f"{src}: {rp.item}: feature point {rp.fp} is given twice"
            if strict:
                raise FdpError(f"{problem}; keep one definition")
            warnings.append(f"{problem}; the first definition is kept")
            continue
        if rp.position is not None and not rp.snap:
            references[rp.fp] = np.asarray(rp.position, dtype=np.float64)
            continue
        vertex, dist = _vertex_of(rp, mesh, src, warnings)
        if not used[vertex]:
            warnings.append(
                f"{src}: {rp.item}: vertex {vertex} is not used by any face, so FP {rp.fp} "
                "cannot deform anything; pick a vertex of the face surface"
            )
        if vertex in owner:
            problem = (
                f"{src}: {rp.item}: feature points {owner[vertex]} and {rp.fp} are both on "
                f"vertex {vertex}"
            )
            if strict:
                raise FdpError(f"{problem}; give each feature point its own vertex")
            warnings.append(f"{problem}; {rp.fp} is dropped")
            continue
        owner[vertex] = rp.fp
        points[rp.fp] = FdpPoint(
            fp=rp.fp,
            vertex=vertex,
            mask=rp.mask,
            snapped_distance=dist,
            given_position=None if rp.position is None else np.asarray(rp.position, np.float64),
            confidence=rp.confidence,
        )
    return points, references


def _resolve_links(
    raw: RawFdp,
    points: dict[FeaturePoint, FdpPoint],
    references: dict[FeaturePoint, NDArray[np.float64]],
    strict: bool,
    warnings: list[str],
) -> dict[FeaturePoint, FdpLink]:
    """The links whose two points are on the mesh; the others are errors (``strict``) or are
    dropped with a warning (the lint and the importers, which go on to report the rest)."""
    out: dict[FeaturePoint, FdpLink] = {}
    for follower, link in raw.links.items():
        bad = next((k for k in (follower, link.leader) if k not in points), None)
        if bad is None:
            out[follower] = link
            continue
        role = "following point" if bad == follower else "leader"
        where = "is kept off the mesh" if bad in references else "is not defined in points"
        problem = f"{raw.source}: links.{follower}: the {role} {bad} {where}"
        if strict:
            raise FdpError(f"{problem}; link two feature points that are on the mesh")
        warnings.append(f"{problem}; the link is dropped")
    return out


def _vertex_of(rp: RawPoint, mesh: Mesh, src: str, warnings: list[str]) -> tuple[int, float | None]:
    n = mesh.vertex_count
    if rp.vertex is None:
        assert rp.position is not None
        idx, dist = mesh.nearest_vertices(np.asarray([rp.position], dtype=np.float64))
        return int(idx[0]), float(dist[0])
    vertex = rp.vertex
    if rp.submesh is not None:
        if rp.submesh in mesh.submeshes:
            local = mesh.submeshes[rp.submesh]
            if not 0 <= vertex < len(local):
                raise FdpError(
                    f"{src}: {rp.item}: vertex {vertex} is out of range for submesh "
                    f"{rp.submesh!r} ({len(local)} vertices); fix the index"
                )
            return int(local[vertex]), None
        if mesh.submeshes:
            raise FdpError(
                f"{src}: {rp.item}: submesh {rp.submesh!r} is not in {mesh.source} "
                f"(it has {', '.join(sorted(mesh.submeshes))}); rename the geometry or the FDP item"
            )
        # A single-geometry mesh: the submesh is the whole mesh.
    if not 0 <= vertex < n:
        raise FdpError(
            f"{src}: {rp.item}: vertex {vertex} is out of range: {mesh.source} has {n} vertices "
            f"(0-based, 0..{n - 1}); fix the index or use the mesh the FDP was made for"
        )
    return vertex, None


def _resolve_part(rr: RawRigidPart, mesh: Mesh, src: str) -> RigidPart:
    if rr.submesh is not None:
        if rr.submesh not in mesh.submeshes:
            have = ", ".join(sorted(mesh.submeshes)) or "none"
            raise FdpError(
                f"{src}: {rr.item}: submesh {rr.submesh!r} is not in {mesh.source} (it has "
                f"{have}); export the part as a named geometry or list its vertices"
            )
        verts = mesh.submeshes[rr.submesh].copy()
    else:
        verts = np.asarray(rr.vertices or [], dtype=np.int64)
    if verts.size == 0:
        raise FdpError(f"{src}: {rr.item}: rigid part has no vertices; list them or drop the part")
    bad = verts[(verts < 0) | (verts >= mesh.vertex_count)]
    if bad.size:
        raise FdpError(
            f"{src}: {rr.item}: vertex {int(bad[0])} is out of range (mesh has "
            f"{mesh.vertex_count} vertices); fix the vertex list"
        )
    if rr.pivot is not None:
        pivot = np.asarray(rr.pivot, dtype=np.float64)
    else:
        # A part without a pivot rotates about its centroid; right for a spherical eyeball.
        pivot = mesh.vertices[verts].mean(axis=0)
    return RigidPart(name=rr.name, vertices=np.unique(verts).astype(np.int64), pivot=pivot)


def load_fdp(path: str | Path, mesh: Mesh, *, strict: bool = True) -> Fdp:
    """Load an FDP file (facecast-fdp/1 JSON, Xface XML or old-Greta text) for ``mesh``."""
    return resolve_fdp(parse_fdp_file(path), mesh, strict=strict)


# -- writing ---------------------------------------------------------------------------------------


def fdp_to_raw(fdp: Fdp) -> RawFdp:
    """The file-level view of ``fdp`` (vertex references), e.g. to save it as JSON."""
    raw = RawFdp(source=fdp.source, format=FORMAT_ID, mesh=fdp.mesh_name)
    for p in fdp.points.values():
        raw.points.append(RawPoint(fp=p.fp, vertex=p.vertex, mask=p.mask, confidence=p.confidence))
    for key, pos in fdp.reference_points.items():
        xyz = (float(pos[0]), float(pos[1]), float(pos[2]))
        raw.points.append(RawPoint(fp=key, position=xyz, snap=False))
    raw.fapu0 = dict(fdp.fapu0)
    for part in fdp.rigid_parts:
        raw.rigid_parts.append(
            RawRigidPart(
                name=part.name,
                vertices=[int(v) for v in part.vertices],
                pivot=(float(part.pivot[0]), float(part.pivot[1]), float(part.pivot[2])),
            )
        )
    if fdp.head_pivot is not None:
        hp = fdp.head_pivot
        raw.head_pivot = (float(hp[0]), float(hp[1]), float(hp[2]))
    raw.visemes = {k: dict(v) for k, v in fdp.viseme_profiles.items()}
    raw.expressions = {k: dict(v) for k, v in fdp.expression_profiles.items()}
    raw.links = dict(fdp.links)
    raw.auto = None if fdp.auto is None else dict(fdp.auto)
    return raw


def fdp_to_json(fdp: Fdp) -> str:
    """``facecast-fdp/1`` JSON text for ``fdp``."""
    return dump_json(fdp_to_raw(fdp))


def save_fdp(fdp: Fdp, path: str | Path) -> None:
    """Write ``fdp`` as ``facecast-fdp/1`` JSON."""
    Path(path).write_text(fdp_to_json(fdp), encoding="utf-8")


# -- FAPU and pivots -------------------------------------------------------------------------------


def _p(fdp: Fdp, vertices: NDArray[np.float64], label: str) -> NDArray[np.float64] | None:
    return fdp.position(FeaturePoint.parse(label), vertices)


def eye_centres(
    fdp: Fdp, vertices: NDArray[np.float64]
) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None, str]:
    """(left, right, how): pupils 3.5/3.6, else eye-corner midpoints, else eyelid midpoints."""
    for how, left_pair, right_pair in (
        ("pupils 3.5/3.6", ("3.5",), ("3.6",)),
        ("eye-corner midpoints (3.7+3.11)/2, (3.12+3.8)/2", ("3.7", "3.11"), ("3.12", "3.8")),
        ("eyelid midpoints (3.1+3.3)/2, (3.2+3.4)/2", ("3.1", "3.3"), ("3.2", "3.4")),
    ):
        left = [_p(fdp, vertices, q) for q in left_pair]
        right = [_p(fdp, vertices, q) for q in right_pair]
        if all(x is not None for x in left) and all(x is not None for x in right):
            lc = np.mean([x for x in left if x is not None], axis=0)
            rc = np.mean([x for x in right if x is not None], axis=0)
            return lc, rc, how
    return None, None, "none"


def compute_fapu0(
    fdp: Fdp, vertices: NDArray[np.float64], *, partial: bool = False
) -> dict[Fapu, float]:
    """FAPU0 distances (mesh units) of the neutral face ``vertices`` (V, 3) (docs/ALGORITHM.md
    §10.2).

    * IRISD0 = 3.1.y - 3.3.y, averaged with 3.2.y - 3.4.y when both eyes are given;
    * ES0 = 3.5.x - 3.6.x (pupils; substitutes: eye-corner midpoints, then eyelid midpoints);
    * ENS0 = eye-line y - 9.15.y (same eye centres; both eyes averaged);
    * MNS0 = 9.15.y - 2.2.y;  MW0 = 8.3.x - 8.4.x.

    Without 9.15 (old Greta heads write a placeholder there) the nose bottom is estimated from
    the mesh, see :func:`estimate_nose_bottom`; the substitute is logged and recorded in
    ``fdp.warnings`` (once).

    Values in ``fdp.fapu0`` win. Returns the five distance FAPUs (AU is a constant, 1e-5 rad).
    A FAPU that cannot be measured (missing points) or comes out non-positive raises
    :class:`FdpError` naming it and the points needed, unless ``partial`` (then it is left out).
    """
    v = np.asarray(vertices, dtype=np.float64)
    out: dict[Fapu, float] = {}
    problems: list[str] = []

    def need(unit: Fapu, points: str, value: float | None, extra: str = "") -> None:
        if unit in fdp.fapu0:
            out[unit] = float(fdp.fapu0[unit])
            return
        if value is None:
            problems.append(f"{unit.value}0 needs feature points {points}{extra}")
        elif not np.isfinite(value) or value <= 0:
            problems.append(
                f"{unit.value}0 = {value:.6g} is not positive (from {points}); check that left "
                "points are at +x, y is up, and upper points are above lower ones"
            )
        else:
            out[unit] = float(value)

    iris = []
    for up, low in (("3.1", "3.3"), ("3.2", "3.4")):
        a, b = _p(fdp, v, up), _p(fdp, v, low)
        if a is not None and b is not None:
            iris.append(float(a[1] - b[1]))
    need(Fapu.IRISD, "3.1 and 3.3 (or 3.2 and 3.4)", float(np.mean(iris)) if iris else None)

    left, right, _how = eye_centres(fdp, v)
    eyes = "3.5 and 3.6 (or eye corners 3.7, 3.11, 3.8, 3.12, or eyelids 3.1-3.4)"
    need(Fapu.ES, eyes, None if left is None or right is None else float(left[0] - right[0]))
    nose = _p(fdp, v, "9.15")
    if nose is None and not {Fapu.ENS, Fapu.MNS} <= set(fdp.fapu0):
        nose = _substitute_nose_bottom(fdp, v)
    ens = None
    if left is not None and right is not None and nose is not None:
        ens = float((left[1] + right[1]) / 2.0 - nose[1])
    need(Fapu.ENS, f"9.15 and {eyes}", ens)
    upper_lip = _p(fdp, v, "2.2")
    mns = None if nose is None or upper_lip is None else float(nose[1] - upper_lip[1])
    need(Fapu.MNS, "9.15 and 2.2", mns)
    lc, rc = _p(fdp, v, "8.3"), _p(fdp, v, "8.4")
    need(Fapu.MW, "8.3 and 8.4", None if lc is None or rc is None else float(lc[0] - rc[0]))

    if problems and not partial:
        raise FdpError(
            f"{fdp.source}: cannot measure FAPU: "
            + "; ".join(problems)
            + '. Add the points, or give the value in "fapu0" (mesh units)'
        )
    return {u: out[u] for u in DISTANCE_FAPUS if u in out}


def estimate_nose_bottom(
    fdp: Fdp, vertices: NDArray[np.float64]
) -> tuple[NDArray[np.float64], int] | None:
    """A stand-in for FP 9.15 (subnasale): (3,) float64 position and its vertex, or None.

    9.15 is where the nose's underside meets the upper lip: on the midline profile, the
    concave corner between the nose tip 9.3 and the top of the upper lip 8.1 (else 2.2). We
    take the midline vertex (|x - 9.3.x| within 2 % of the tip-lip chord) between the two
    heights that lies deepest (along -z) behind the straight chord from 9.3 to 8.1; vertices
    more than one chord length behind it (the back of the head) are not considered. On the
    MediaPipe canonical face this finds the mapped 9.15 exactly. The nostril borders 9.1/9.2
    would not do: they sit near the height of the nose tip (Greta: 1.8 units above this).
    """
    v = np.asarray(vertices, dtype=np.float64)
    tip = _p(fdp, v, "9.3")
    lip = _p(fdp, v, "8.1")
    if lip is None:
        lip = _p(fdp, v, "2.2")
    if tip is None or lip is None or not tip[1] > lip[1]:
        return None
    length = float(np.hypot(lip[1] - tip[1], lip[2] - tip[2]))
    # Depth behind the chord at each vertex's height (positive = deeper into the face).
    slope = (lip[2] - tip[2]) / (lip[1] - tip[1])
    depth = tip[2] + (v[:, 1] - tip[1]) * slope - v[:, 2]
    ok = (
        (np.abs(v[:, 0] - tip[0]) <= 0.02 * length)
        & (v[:, 1] < tip[1])
        & (v[:, 1] > lip[1])
        & (depth < length)
    )
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return None
    best = int(idx[np.argmax(depth[idx])])
    if depth[best] <= 0:
        return None  # a convex profile: no nose-lip corner to find
    return v[best].copy(), best


def _substitute_nose_bottom(fdp: Fdp, v: NDArray[np.float64]) -> NDArray[np.float64] | None:
    found = estimate_nose_bottom(fdp, v)
    if found is None:
        return None
    pos, vertex = found
    note = (
        f"{fdp.source}: no FP 9.15 (nose bottom); ENS0/MNS0 measured from a substitute, vertex "
        f"{vertex} at {np.round(pos, 3).tolist()} (the nose-lip corner of the midline profile "
        "between 9.3 and 8.1); give 9.15 or fapu0 ENS/MNS to override"
    )
    if note not in fdp.warnings:
        fdp.warnings.append(note)
        log.warning("%s", note)
    return pos


def estimate_head_pivot(fdp: Fdp, mesh: Mesh) -> NDArray[np.float64]:
    """A plausible top of the spine (FP 7.1) when the FDP gives none, (3,) float64 mesh units.

    The atlas sits about under the ear canals, at roughly the height of the ear lobes and the
    base of the nose. So:

    * x: the midline, the mean x of the midline points present (2.1, 2.2, 8.1, 9.3, 9.15), else
      the bounding-box centre;
    * y: the height of the nose bottom 9.15, else of the ear lobes 10.5/10.6, else of the nose
      tip 9.3, else 45 % up the bounding box;
    * z: the mean depth of the ear points present (10.1-10.10); a face mask without ears
      (MediaPipe) gets 1.6 × the eye separation behind the nose tip 9.3 (about 10 cm for an adult
      with 6.3 cm between the pupils); else 55 % of the bounding-box depth behind the front.
    """
    v = mesh.vertices
    used = mesh.used_vertices()
    lo, hi = v[used].min(axis=0), v[used].max(axis=0)

    def present(labels: tuple[str, ...]) -> list[NDArray[np.float64]]:
        return [q for q in (_p(fdp, v, s) for s in labels) if q is not None]

    mids = present(("2.1", "2.2", "8.1", "9.3", "9.15"))
    x = float(np.mean([q[0] for q in mids])) if mids else float((lo[0] + hi[0]) / 2)
    y_sources = (present(("9.15",)), present(("10.5", "10.6")), present(("9.3",)))
    y = next(
        (float(np.mean([q[1] for q in qs])) for qs in y_sources if qs),
        float(lo[1] + 0.45 * (hi[1] - lo[1])),
    )
    ears = present(tuple(f"10.{i}" for i in range(1, 11)))
    left, right, _ = eye_centres(fdp, v)
    tip = _p(fdp, v, "9.3")
    if ears:
        z = float(np.mean([q[2] for q in ears]))
    elif left is not None and right is not None and left[0] > right[0]:
        front = float(tip[2]) if tip is not None else float(hi[2])
        z = front - 1.6 * float(left[0] - right[0])
    else:
        z = float(hi[2] - 0.55 * (hi[2] - lo[2]))
    return np.array([x, y, z], dtype=np.float64)


def detach_far_points(fdp: Fdp, mesh: Mesh, tolerance: float | None = None) -> list[str]:
    """Turn snapped points farther than ``tolerance`` from the mesh into off-mesh references.

    A position that lands far from every vertex (a tongue point on a head without a tongue)
    would otherwise make its FAPs drag an unrelated vertex. ``tolerance`` defaults to 1 % of the
    bounding-box diagonal. Returns one message per detached point.
    """
    tol = 0.01 * mesh.bbox_diagonal if tolerance is None else tolerance
    notes: list[str] = []
    for key, point in list(fdp.points.items()):
        if point.snapped_distance is not None and point.snapped_distance > tol:
            notes.append(
                f"{fdp.source}: FP {key} is {point.snapped_distance:.3g} from the nearest vertex "
                f"(tolerance {tol:.3g}); kept off the mesh (its FAPs will have no effect)"
            )
            del fdp.points[key]
            if point.given_position is not None:
                fdp.reference_points[key] = point.given_position.copy()
            for follower, link in list(fdp.links.items()):
                if key in (follower, link.leader):
                    del fdp.links[follower]
                    notes.append(
                        f"{fdp.source}: the link {follower} -> {link.leader} is dropped: FP "
                        f"{key} is off the mesh"
                    )
    fdp.reference_points = dict(sorted(fdp.reference_points.items()))
    return notes
