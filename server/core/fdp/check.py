"""Lint an FDP against its mesh: what will look wrong once FAPs start moving the face.

:func:`check_fdp` returns structured :class:`Finding` records (severity, code, feature point,
vertex, message, fix) so the same results drive the ``facecast fdp check`` table, its ``--json``
output and the web heat-map. Checks, in order:

* ``import``: what the importer skipped or guessed (placeholders, estimated head pivot);
* ``duplicate``: a feature point given twice, or two feature points on one vertex;
* ``far``: a point given by position lands farther than 1 % of the bounding-box diagonal from
  every vertex;
* ``missing``: a feature point some FAP moves is absent (its FAPs will do nothing); points the
  FAPU need are errors unless the file gives that FAPU;
* ``unpaired`` / ``side``: a left point without its right twin; a left point not at +x
  (the mesh may be mirrored: +x must be the face's own left);
* ``order``: upper points (2.2, 8.1, 3.1, 3.2) below their lower twins;
* ``fapu`` / ``ratio``: a FAPU that cannot be measured, or FAPU ratios outside human ranges
  (:data:`PLAUSIBLE_RATIOS`);
* ``components``: the mesh falls apart into pieces that are not rigid parts;
* ``closed``: the mouth or an eye is closed by faces across the aperture (the surface path
  from the upper to the lower lip is shorter than the detour round a corner would be);
* ``rigid``: eyeball FAPs without eye rigid parts (they are ignored);
* ``confidence``: a point ``fdp auto`` placed with a confidence below 0.5 (review it).
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.faps import FAPS, Fapu
from protocol.feature_points import FeaturePoint
from server.core.fdp.formats import parse_fdp_file
from server.core.fdp.model import Fdp, compute_fapu0, eye_centres, resolve_fdp
from server.core.fdp.raw import RawFdp
from server.core.mesh import Mesh
from server.errors import FdpError

#: Snap distance above which a point counts as off the mesh, as a fraction of the bbox diagonal.
FAR_FRACTION = 0.01

#: Plausible FAPU0 ratios for a human face (min, max). Measured references: the MediaPipe
#: canonical face (MW/ES 0.78, ENS/MNS 2.48, ES/ENS 1.34, IRISD/ES 0.11), Xface alice
#: (0.72, 1.70, 1.35, 0.23), Android-Xface Yoda (0.85, 1.25, 1.17, 0.57); adult averages are
#: about 5 cm mouth width, 6.3 cm between the pupils, 4.5 cm eye line to nose base and
#: 1.5-2 cm nose base to the lips. The ranges leave room for cartoon faces, not for swapped axes.
PLAUSIBLE_RATIOS: dict[tuple[Fapu, Fapu], tuple[float, float]] = {
    (Fapu.MW, Fapu.ES): (0.5, 1.3),
    (Fapu.ENS, Fapu.MNS): (1.0, 4.0),
    (Fapu.ES, Fapu.ENS): (0.8, 2.0),
    (Fapu.IRISD, Fapu.ES): (0.05, 0.6),
}

_FP_IN_MESSAGE = re.compile(r"\(FP (\d+\.\d+)\)")

_EYEBALL_FAPS = {"left_eye": (23, 25, 27), "right_eye": (24, 26, 28)}


class Severity(Enum):
    ERROR = "error"  # the face will deform wrongly or cannot be served
    WARNING = "warning"  # some FAPs will misbehave or do nothing
    INFO = "info"  # worth knowing, often expected (no tongue on a face mask)


_ORDER = {Severity.ERROR: 0, Severity.WARNING: 1, Severity.INFO: 2}


@dataclass(frozen=True)
class Finding:
    """One lint result. ``point`` is a feature-point label or None; ``vertex`` 0-based or None."""

    severity: Severity
    code: str
    message: str
    fix: str
    point: str | None = None
    vertex: int | None = None
    value: float | None = None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["severity"] = self.severity.value
        return d


def _find(
    severity: Severity,
    code: str,
    message: str,
    fix: str,
    point: FeaturePoint | None = None,
    vertex: int | None = None,
    value: float | None = None,
) -> Finding:
    return Finding(
        severity, code, message, fix, None if point is None else point.label, vertex, value
    )


def check_fdp(mesh: Mesh, fdp: RawFdp | str | Path) -> list[Finding]:
    """Lint an FDP (parsed, or a path to any supported format) against ``mesh``.

    Findings are sorted errors first. Unparseable files still raise :class:`FdpError`.
    """
    raw = fdp if isinstance(fdp, RawFdp) else parse_fdp_file(fdp)
    findings: list[Finding] = []
    findings += _duplicates(raw, mesh)
    resolved = resolve_fdp(raw, mesh, strict=False)
    for w in raw.warnings:
        m = _FP_IN_MESSAGE.search(w)
        findings.append(
            _find(
                Severity.INFO,
                "import",
                w,
                "nothing to do unless the point is needed",
                point=FeaturePoint.parse(m.group(1)) if m else None,
            )
        )
    if resolved.head_pivot_estimated and resolved.head_pivot is not None:
        findings.append(
            _find(
                Severity.INFO,
                "import",
                f"no head pivot (7.1) given; estimated at "
                f"{np.round(resolved.head_pivot, 3).tolist()}",
                'give "head_pivot": [x, y, z] (top of the spine) in the FDP',
                point=FeaturePoint(7, 1),
            )
        )
    findings += check_resolved(mesh, resolved)
    findings += _resolution_notes(raw, resolved, findings)
    findings.sort(key=lambda f: (_ORDER[f.severity], f.code, _fp_key(f.point)))
    return findings


def _resolution_notes(raw: RawFdp, resolved: Fdp, findings: list[Finding]) -> list[Finding]:
    """The notes resolving and measuring the FDP recorded (a substitute nose bottom, a mesh name
    that differs) that no finding says yet: the table is their one place (``fdp check`` does
    not log them too)."""
    said = {f.message for f in findings}
    out = []
    for note in resolved.warnings:
        if note in raw.warnings or note in said or "no head pivot" in note:
            continue  # the raw notes and the pivot are findings of their own above
        message, sep, fix = note.partition("; give ")
        m = _FP_IN_MESSAGE.search(message)
        out.append(
            _find(
                Severity.INFO,
                "import",
                message,
                f"give {fix}" if sep else "nothing to do unless the value is wrong",
                point=FeaturePoint.parse(m.group(1)) if m else None,
            )
        )
    return out


def _fp_key(label: str | None) -> tuple[int, int]:
    if label is None:
        return (0, 0)
    fpt = FeaturePoint.parse(label)
    return (fpt.group, fpt.index)


def _duplicates(raw: RawFdp, mesh: Mesh) -> list[Finding]:
    out: list[Finding] = []
    seen: dict[FeaturePoint, str] = {}
    owner: dict[int, FeaturePoint] = {}
    for rp in raw.points:
        if rp.fp in seen:
            out.append(
                _find(
                    Severity.ERROR,
                    "duplicate",
                    f"{rp.item}: feature point {rp.fp} is given twice (first at {seen[rp.fp]})",
                    "keep one definition",
                    point=rp.fp,
                )
            )
            continue
        seen[rp.fp] = rp.item
        if rp.position is not None and not rp.snap:
            continue
        if rp.vertex is not None:
            vertex = rp.vertex
            if rp.submesh is not None and rp.submesh in mesh.submeshes:
                local = mesh.submeshes[rp.submesh]
                if not 0 <= vertex < len(local):
                    continue  # resolve_fdp reports the range error
                vertex = int(local[vertex])
        else:
            assert rp.position is not None
            idx, _ = mesh.nearest_vertices(np.asarray([rp.position], dtype=np.float64))
            vertex = int(idx[0])
        if vertex in owner:
            out.append(
                _find(
                    Severity.ERROR,
                    "duplicate",
                    f"{rp.item}: feature points {owner[vertex]} and {rp.fp} are both on vertex "
                    f"{vertex}",
                    "give each feature point its own vertex",
                    point=rp.fp,
                    vertex=vertex,
                )
            )
        else:
            owner[vertex] = rp.fp
    return out


def check_resolved(mesh: Mesh, fdp: Fdp) -> list[Finding]:
    """The checks that need only the resolved FDP (usable on a face that is already loaded)."""
    out: list[Finding] = []
    v = mesh.vertices
    diag = mesh.bbox_diagonal
    out += _far(fdp, diag, set(mesh.used_vertices().tolist()))
    out += _missing(fdp)
    out += _sides(fdp, v, diag)
    out += _order(fdp, v)
    out += _fapu(fdp, v)
    out += _components(mesh, fdp)
    out += _closed(mesh, fdp)
    out += _rigid(fdp)
    out += _confidence(fdp)
    return out


LOW_CONFIDENCE = 0.5
"""Points an automatic tagger placed with less confidence than this are listed for review."""


def _confidence(fdp: Fdp) -> list[Finding]:
    """Points ``fdp auto`` was unsure of: worth a look (the page shows them red)."""
    return [
        _find(
            Severity.WARNING,
            "confidence",
            f"FP {key} ({key.description}) was placed automatically with confidence "
            f"{p.confidence:.2f} (below {LOW_CONFIDENCE})",
            "check it on the page (drag the marker onto the right spot) or name its vertex",
            point=key,
            vertex=p.vertex,
            value=p.confidence,
        )
        for key, p in fdp.points.items()
        if p.confidence is not None and p.confidence < LOW_CONFIDENCE
    ]


def _far(fdp: Fdp, diag: float, used: set[int]) -> list[Finding]:
    tol = FAR_FRACTION * diag
    out = []
    for key, p in fdp.points.items():
        if p.vertex not in used:
            out.append(
                _find(
                    Severity.ERROR,
                    "unused",
                    f"FP {key} is on vertex {p.vertex}, which no face uses",
                    "pick a vertex of the face surface",
                    point=key,
                    vertex=p.vertex,
                )
            )
        if p.snapped_distance is not None and p.snapped_distance > tol:
            out.append(
                _find(
                    Severity.WARNING,
                    "far",
                    f"FP {key} ({key.description}) was snapped {p.snapped_distance:.3g} mesh units "
                    f"to vertex {p.vertex} (more than 1 % of the size, {tol:.3g})",
                    "move the position onto the surface, name the vertex, or mark it "
                    '"snap": false if it is off the mesh on purpose',
                    point=key,
                    vertex=p.vertex,
                    value=p.snapped_distance,
                )
            )
    return out


_FAPU_POINTS: dict[Fapu, tuple[str, ...]] = {
    Fapu.IRISD: ("3.1", "3.3"),
    Fapu.ES: (),  # substitutes exist; reported by _fapu when nothing works
    Fapu.ENS: ("9.15",),
    Fapu.MNS: ("9.15", "2.2"),
    Fapu.MW: ("8.3", "8.4"),
}


def _missing(fdp: Fdp) -> list[Finding]:
    moved: dict[FeaturePoint, list[int]] = {}
    for f in FAPS:
        for q in f.feature_points:
            moved.setdefault(q, []).append(f.number)
    need_for_fapu = {
        FeaturePoint.parse(s): unit
        for unit, labels in _FAPU_POINTS.items()
        if unit not in fdp.fapu0
        for s in labels
    }
    out = []
    for key in sorted(moved):
        if key in fdp.points:
            continue
        numbers = sorted(moved[key])
        names = ", ".join(f"{n} {next(f.name for f in FAPS if f.number == n)}" for n in numbers)
        if key in fdp.reference_points:
            out.append(
                _find(
                    Severity.INFO,
                    "missing",
                    f"FP {key} ({key.description}) is off the mesh: FAPs {names} will do nothing",
                    "expected when the mesh lacks that part (eyeballs, tongue); otherwise put it "
                    "on a vertex",
                    point=key,
                )
            )
            continue
        severity = Severity.ERROR if key in need_for_fapu else Severity.WARNING
        extra = f"; FAPU {need_for_fapu[key].value}0 needs it" if key in need_for_fapu else ""
        out.append(
            _find(
                severity,
                "missing",
                f"FP {key} ({key.description}) is not defined: FAPs {names} will do nothing{extra}",
                f"add {key} to the FDP"
                + (f' or give "fapu0": {{"{need_for_fapu[key].value}": ..}}' if extra else "")
                + " (ignore if the mesh has no such part)",
                point=key,
            )
        )
    return out


def _midline_x(fdp: Fdp, v: NDArray[np.float64]) -> float:
    mids = [fdp.position(FeaturePoint.parse(s), v) for s in ("2.1", "2.2", "8.1", "9.3", "9.15")]
    xs = [float(p[0]) for p in mids if p is not None]
    if xs:
        return float(np.median(xs))
    if fdp.head_pivot is not None:
        return float(fdp.head_pivot[0])
    return float(np.median(v[:, 0]))


def _sides(fdp: Fdp, v: NDArray[np.float64], diag: float) -> list[Finding]:
    out = []
    mid = _midline_x(fdp, v)
    eps = 1e-4 * diag
    wrong = 0
    sided = 0
    for key in fdp.points:
        if key.side == 0:
            continue
        if key.mirror not in fdp.points and key.mirror not in fdp.reference_points:
            out.append(
                _find(
                    Severity.WARNING,
                    "unpaired",
                    f"FP {key} ({key.description}) has no counterpart {key.mirror}",
                    f"add {key.mirror} so that symmetric FAPs move both sides",
                    point=key,
                )
            )
        sided += 1
        x = float(v[fdp.points[key].vertex][0]) - mid
        if key.side * x <= eps:
            wrong += 1
            side = "left (+x)" if key.side > 0 else "right (-x)"
            out.append(
                _find(
                    Severity.ERROR,
                    "side",
                    f"FP {key} ({key.description}) should be on the face's {side} but is at "
                    f"x - midline = {x:.3g}",
                    "swap the left/right labels, or mirror the mesh so +x is the face's own left",
                    point=key,
                    vertex=fdp.points[key].vertex,
                    value=x,
                )
            )
    if sided and wrong == sided:
        out.append(
            _find(
                Severity.ERROR,
                "side",
                "every left point is at -x: the mesh is mirrored (MPEG-4 wants +x = the face's "
                "own left, +y up, +z out of the face)",
                "flip x in the modelling tool (and reverse the triangle winding)",
            )
        )
    return out


_UPPER_LOWER = (("2.2", "2.3"), ("8.1", "8.2"), ("3.1", "3.3"), ("3.2", "3.4"), ("2.10", "2.1"))


def _order(fdp: Fdp, v: NDArray[np.float64]) -> list[Finding]:
    out = []
    for up, low in _UPPER_LOWER:
        a, b = fdp.position(FeaturePoint.parse(up), v), fdp.position(FeaturePoint.parse(low), v)
        if a is None or b is None:
            continue
        gap = float(a[1] - b[1])
        # Lips in contact make 2.2/2.3 nearly coincide; only a clear inversion is an error.
        scale = float(np.linalg.norm(a - b)) + 1e-12
        if gap < 0 and -gap > 0.5 * scale:
            out.append(
                _find(
                    Severity.WARNING,
                    "order",
                    f"FP {up} is {-gap:.3g} below FP {low}; upper points should be above",
                    "check the labels, or that +y is up",
                    point=FeaturePoint.parse(up),
                    value=gap,
                )
            )
    return out


def _fapu(fdp: Fdp, v: NDArray[np.float64]) -> list[Finding]:
    out = []
    try:
        compute_fapu0(fdp, v)
    except FdpError as exc:
        out.append(
            _find(
                Severity.ERROR,
                "fapu",
                str(exc).split(": ", 1)[-1],
                'add the named points or give "fapu0" values in mesh units',
            )
        )
    fapu = compute_fapu0(fdp, v, partial=True)
    for (num, den), (lo, hi) in PLAUSIBLE_RATIOS.items():
        if num in fapu and den in fapu and fapu[den] > 0:
            ratio = fapu[num] / fapu[den]
            if not lo <= ratio <= hi:
                out.append(
                    _find(
                        Severity.WARNING,
                        "ratio",
                        f"{num.value}0/{den.value}0 = {ratio:.3g} is outside the plausible "
                        f"human range {lo}..{hi} ({num.value}0 = {fapu[num]:.4g}, "
                        f"{den.value}0 = {fapu[den]:.4g})",
                        "check the points these FAPU are measured from (docs/FDP.md) or the "
                        '"fapu0" values',
                        value=ratio,
                    )
                )
    _, _, how = eye_centres(fdp, v)
    if Fapu.ES not in fdp.fapu0 and how not in ("pupils 3.5/3.6", "none"):
        out.append(
            _find(
                Severity.INFO,
                "fapu",
                f"no pupil centres 3.5/3.6: ES0 and ENS0 use the {how}",
                'give 3.5/3.6 (as "snap": false positions if off the mesh) or "fapu0"',
            )
        )
    return out


def _components(mesh: Mesh, fdp: Fdp) -> list[Finding]:
    labels = mesh.component_labels()
    count = int(labels.max() + 1) if labels.size and labels.max() >= 0 else 0
    if count <= 1:
        return []
    rigid = np.zeros(mesh.vertex_count, dtype=bool)
    for part in fdp.rigid_parts:
        rigid[part.vertices] = True
    out = []
    for comp in range(1, count):
        members = labels == comp
        if rigid[members].all():
            continue
        size = int(members.sum())
        on_it = [k for k, p in fdp.points.items() if labels[p.vertex] == comp]
        first = int(np.flatnonzero(members)[0])
        out.append(
            _find(
                Severity.WARNING if on_it else Severity.INFO,
                "components",
                f"mesh piece {comp} ({size} vertices, e.g. vertex {first}) is not connected to "
                f"the main surface and is not a rigid part"
                + (f"; it carries FP {', '.join(map(str, on_it))}" if on_it else ""),
                "weld it to the face, declare it a rigid part, or ignore it if it should move "
                "only with the head",
                vertex=first,
            )
        )
    return out


_APERTURES = (
    ("mouth (inner lips)", "2.2", "2.3", ("2.4", "2.5")),
    ("mouth (outer lips)", "8.1", "8.2", ("8.3", "8.4")),
    ("left eye", "3.1", "3.3", ("3.7", "3.11")),
    ("right eye", "3.2", "3.4", ("3.12", "3.8")),
)


def _closed(mesh: Mesh, fdp: Fdp) -> list[Finding]:
    """An open aperture forces any surface path from the upper to the lower lid/lip round a
    corner, so it is at least about the aperture's width; faces across it make it short."""
    from scipy.sparse.csgraph import dijkstra

    v = mesh.vertices
    graph = mesh.edge_graph()
    out = []
    reported_mouth = False
    for what, up, low, corners in _APERTURES:
        a, b = FeaturePoint.parse(up), FeaturePoint.parse(low)
        if a not in fdp.points or b not in fdp.points:
            continue
        if what.startswith("mouth") and reported_mouth:
            continue
        va, vb = fdp.points[a].vertex, fdp.points[b].vertex
        path = float(dijkstra(graph, directed=False, indices=va)[vb])
        euclid = float(np.linalg.norm(v[va] - v[vb]))
        ca, cb = (FeaturePoint.parse(c) for c in corners)
        if ca in fdp.points and cb in fdp.points:
            width = float(np.linalg.norm(v[fdp.points[ca].vertex] - v[fdp.points[cb].vertex]))
            closed = path < 0.6 * width
            rule = f"shorter than 0.6 × the width {corners[0]}-{corners[1]} ({width:.3g})"
        else:
            closed = path < 2.0 * euclid
            rule = f"less than twice the straight distance ({euclid:.3g})"
        if math.isinf(path):
            continue  # different pieces: certainly not joined
        if closed:
            if what.startswith("mouth"):
                reported_mouth = True
            out.append(
                _find(
                    Severity.ERROR,
                    "closed",
                    f"the {what} is closed: the surface path {up}→{low} is {path:.3g}, {rule}",
                    "open it: delete the faces that join the upper and lower "
                    + ("lip" if what.startswith("mouth") else "eyelid")
                    + " across the opening (faces whose corners all lie on its contour)",
                    point=a,
                    vertex=va,
                    value=path,
                )
            )
    return out


def _rigid(fdp: Fdp) -> list[Finding]:
    out = []
    for part, numbers in _EYEBALL_FAPS.items():
        if fdp.rigid_part(part) is None:
            out.append(
                _find(
                    Severity.INFO,
                    "rigid",
                    f"no {part} rigid part: eyeball FAPs {', '.join(map(str, numbers))} "
                    "are ignored",
                    f'add {{"name": "{part}", "submesh": ..}} to "rigid_parts" if the mesh has '
                    "eyeballs",
                )
            )
    return out


def format_table(findings: list[Finding]) -> str:
    """A plain-text table (severity, code, point, message / fix) for the terminal."""
    if not findings:
        return "no findings\n"
    lines = []
    for f in findings:
        where = f.point or "-"
        if f.vertex is not None:
            where += f" v{f.vertex}"
        lines.append(f"{f.severity.value:<7} {f.code:<10} {where:<12} {f.message}")
        lines.append(f"{'':<7} {'':<10} {'':<12} fix: {f.fix}")
    counts = {s: sum(1 for f in findings if f.severity is s) for s in Severity}
    lines.append(
        f"{counts[Severity.ERROR]} error(s), {counts[Severity.WARNING]} warning(s), "
        f"{counts[Severity.INFO]} note(s)"
    )
    return "\n".join(lines) + "\n"
