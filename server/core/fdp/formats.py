"""FDP file formats, parsed into a mesh-independent :class:`RawFdp`.

Three formats are read:

* ``facecast-fdp/1`` (JSON): ours, documented in ``docs/FDP.md``; also written by
  :func:`dump_json`.
* Xface ``.fdp`` (XML, root ``<xfdp>``): FAPU0 header, ``<fdp affects= index= name=>`` items whose
  ``index`` is a vertex of the named submesh, ``<influence fap=>`` with **0-based** FAP numbers,
  ``<bind item= submesh= pivotX..>`` with the pivot stored negated (mpeg4.md §4, §7.1).
* old Greta ``<head>_FDPs.txt``: ``#START`` / ``GROUP g n`` ... ``END`` header, then
  ``#GROUP g`` sections of ``x y z #vertex`` rows (0-based vertex; ``#-1`` = use the coordinates).

Parsing never needs the mesh: :func:`server.core.fdp.model.resolve_fdp` turns a
:class:`RawFdp` into an :class:`server.core.fdp.model.Fdp` for a given mesh (range checks,
snapping, duplicates). That split is what lets ``alice.fdp``, whose meshes are lost, be parsed
and tested on its own.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from protocol.errors import TableError
from protocol.faps import NUM_FAPS, Fapu
from protocol.feature_points import FeaturePoint
from server.errors import FdpError

FORMAT_ID = "facecast-fdp/1"

#: Rigid part names the deformation understands.
RIGID_PART_NAMES: tuple[str, ...] = (
    "left_eye",
    "right_eye",
    "upper_teeth",
    "lower_teeth",
    "tongue",
)

_XFACE_BIND_TO_PART: dict[str, str] = {
    "LeftEye": "left_eye",
    "RightEye": "right_eye",
    "UpperTeeth": "upper_teeth",
    "LowerTeeth": "lower_teeth",
    "Tongue": "tongue",
}

_FAPU0_KEYS: dict[str, Fapu] = {
    "IRISD0": Fapu.IRISD,
    "ES0": Fapu.ES,
    "ENS0": Fapu.ENS,
    "MNS0": Fapu.MNS,
    "MW0": Fapu.MW,
}


@dataclass
class RawPoint:
    """One feature point as written in a file, before it is tied to a mesh.

    Exactly one of ``vertex`` (0-based, into ``submesh`` when given, else the whole mesh) and
    ``position`` (x, y, z in mesh units) is set. ``snap=False`` keeps a position off the mesh
    (pupil centres, 7.1). ``item`` says where the point came from, for messages.
    """

    fp: FeaturePoint
    vertex: int | None = None
    position: tuple[float, float, float] | None = None
    mask: tuple[bool, bool, bool] = (True, True, True)
    snap: bool = True
    submesh: str | None = None
    item: str = ""


@dataclass
class RawRigidPart:
    """A rigid part (eye, teeth, tongue) as written: by vertex list or by submesh name."""

    name: str
    vertices: list[int] | None = None
    submesh: str | None = None
    pivot: tuple[float, float, float] | None = None
    item: str = ""


LINK_FACTOR_LIMIT = 2.0
"""Link factors must lie in [-2, 2]: a follower moving more than twice its leader is a typo."""


@dataclass(frozen=True)
class FdpLink:
    """A feature point that follows another FP's FAP-driven displacement (a rigid jaw).

    ``leader``: the FP whose FAP rows are copied. ``factor``: (fx, fy, fz) per axis, each finite
    and in [-2, 2]: along axis a the follower moves ``factor[a]`` x the leader's displacement
    on that axis, on top of whatever its own FAPs do. Links are one level deep: a leader is
    never itself a follower.
    """

    leader: FeaturePoint
    factor: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass
class XfaceInfluence:
    """One Xface ``<fdp>`` item's area of influence (kept for reference; not used to deform).

    ``faps`` are (1-based FAP number, influence type, weight).
    """

    fp: FeaturePoint
    submesh: str
    control_vertex: int
    indices: list[int]
    faps: list[tuple[int, str, float]]


@dataclass
class RawFdp:
    """An FDP file's content, independent of any mesh."""

    source: str
    format: str
    mesh: str | None = None
    points: list[RawPoint] = field(default_factory=list)
    fapu0: dict[Fapu, float] = field(default_factory=dict)
    rigid_parts: list[RawRigidPart] = field(default_factory=list)
    head_pivot: tuple[float, float, float] | None = None
    visemes: dict[int, dict[int, float]] = field(default_factory=dict)
    expressions: dict[int, dict[int, float]] = field(default_factory=dict)
    influences: list[XfaceInfluence] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    comment: str | None = None
    links: dict[FeaturePoint, FdpLink] = field(default_factory=dict)
    """follower -> link; only ``facecast-fdp/1`` JSON has links (Xface/Greta files have none)."""


# -- helpers --------------------------------------------------------------------------------------


def _fail(src: str, item: str, problem: str, fix: str) -> FdpError:
    return FdpError(f"{src}: {item}: {problem}; {fix}")


def _parse_fp(src: str, item: str, label: str) -> FeaturePoint:
    try:
        return FeaturePoint.parse(label)
    except TableError as exc:
        raise _fail(src, item, str(exc), "use a label from the MPEG-4 list (docs/FDP.md)") from exc


def _finite_triplet(src: str, item: str, value: Any) -> tuple[float, float, float]:
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise _fail(src, item, f"expected [x, y, z], got {value!r}", "give three numbers")
    try:
        x, y, z = (float(c) for c in value)
    except (TypeError, ValueError) as exc:
        raise _fail(src, item, f"not numbers: {value!r}", "give three numbers") from exc
    if not all(math.isfinite(c) for c in (x, y, z)):
        raise _fail(src, item, f"non-finite coordinate {value!r}", "give finite numbers")
    return (x, y, z)


def _finite_number(src: str, item: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _fail(src, item, f"expected a number, got {value!r}", "give a number")
    v = float(value)
    if not math.isfinite(v):
        raise _fail(src, item, f"non-finite value {value!r}", "give a finite number")
    return v


def parse_mask(src: str, item: str, text: Any) -> tuple[bool, bool, bool]:
    """Parse an axis mask such as ``"xyz"``, ``"y"`` or ``"xz"`` into (x, y, z) flags."""
    if (
        not isinstance(text, str)
        or not text
        or set(text) - set("xyz")
        or len(set(text)) != len(text)
    ):
        raise _fail(
            src,
            item,
            f"bad mask {text!r}",
            'use a non-empty combination of the letters x, y, z such as "xyz" or "y"',
        )
    return ("x" in text, "y" in text, "z" in text)


def mask_text(mask: tuple[bool, bool, bool]) -> str:
    return "".join(c for c, on in zip("xyz", mask, strict=True) if on)


def _is_small_decimal(text: Any) -> bool:
    """A short ASCII digit string: ``str.isdigit`` alone admits "²", which int() refuses."""
    t = str(text)
    return 0 < len(t) <= 6 and t.isascii() and t.isdigit()


def _parse_profiles(src: str, key: str, value: Any, max_id: int) -> dict[int, dict[int, float]]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise _fail(src, key, "expected an object {id: {fap: value}}", "see docs/FDP.md")
    out: dict[int, dict[int, float]] = {}
    for ident, faps in value.items():
        item = f"{key}.{ident}"
        if not _is_small_decimal(ident) or not 0 <= int(ident) <= max_id:
            raise _fail(src, item, f"unknown id {ident!r}", f"use 0..{max_id}")
        if not isinstance(faps, dict):
            raise _fail(src, item, "expected {fap number: value}", "see docs/FDP.md")
        profile: dict[int, float] = {}
        for fap_key, v in faps.items():
            sub = f"{item}.{fap_key}"
            if not _is_small_decimal(fap_key) or not 3 <= int(fap_key) <= NUM_FAPS:
                raise _fail(src, sub, f"FAP {fap_key!r} is not a low-level FAP", "use 3..68")
            profile[int(fap_key)] = _finite_number(src, sub, v)
        out[int(ident)] = profile
    return out


# -- facecast-fdp/1 -------------------------------------------------------------------------------


def parse_json(text: str, source: str) -> RawFdp:
    """Parse a ``facecast-fdp/1`` JSON document (see docs/FDP.md)."""
    src = source
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FdpError(f"{src}:{exc.lineno}: not valid JSON ({exc.msg})") from exc
    except ValueError as exc:  # an integer literal beyond Python's 4300-digit conversion limit
        raise FdpError(f"{src}: not a usable JSON document ({exc})") from exc
    except RecursionError as exc:
        # The C decoder recurses once per nested array/object; an FDP is a few levels deep.
        raise FdpError(
            f"{src}: JSON nested too deeply to read; an FDP file is an object a few levels deep"
        ) from exc
    if not isinstance(doc, dict):
        raise _fail(src, "top level", "expected a JSON object", "see docs/FDP.md")
    if doc.get("format") != FORMAT_ID:
        raise _fail(src, "format", f"is {doc.get('format')!r}", f'set "format": "{FORMAT_ID}"')
    known = {
        "format", "comment", "mesh", "points", "fapu0", "rigid_parts", "head_pivot",
        "visemes", "expressions", "links",
    }  # fmt: skip
    unknown = sorted(set(doc) - known)
    if unknown:
        raise _fail(
            src, unknown[0], "unknown field", f"remove it (known: {', '.join(sorted(known))})"
        )
    raw = RawFdp(source=src, format=FORMAT_ID)
    comment = doc.get("comment")
    if comment is not None and not isinstance(comment, str):
        raise _fail(src, "comment", "must be a string", "write the comment as one string")
    raw.comment = comment
    mesh = doc.get("mesh")
    if mesh is not None and not isinstance(mesh, str):
        raise _fail(src, "mesh", "must be a file name", 'e.g. "mesh": "head.obj"')
    raw.mesh = mesh

    points = doc.get("points", {})
    if not isinstance(points, dict):
        raise _fail(src, "points", "expected an object keyed by feature point", 'e.g. {"2.1": ..}')
    for label, spec in points.items():
        item = f"points.{label}"
        fpt = _parse_fp(src, item, label)
        if not isinstance(spec, dict):
            raise _fail(src, item, f"expected an object, got {spec!r}", '{"vertex": 152}')
        extra = set(spec) - {"vertex", "position", "mask", "snap", "submesh", "comment"}
        if extra:
            raise _fail(src, f"{item}.{sorted(extra)[0]}", "unknown field", "remove it")
        has_v, has_p = "vertex" in spec, "position" in spec
        if has_v == has_p:
            raise _fail(src, item, "needs exactly one of vertex / position", '{"vertex": 152}')
        rp = RawPoint(fp=fpt, item=item)
        if has_v:
            v = spec["vertex"]
            if isinstance(v, bool) or not isinstance(v, int):
                raise _fail(
                    src, f"{item}.vertex", f"{v!r} is not an integer", "give a 0-based index"
                )
            rp.vertex = v
        else:
            rp.position = _finite_triplet(src, f"{item}.position", spec["position"])
        if "mask" in spec:
            rp.mask = parse_mask(src, f"{item}.mask", spec["mask"])
        if "snap" in spec:
            if not isinstance(spec["snap"], bool):
                raise _fail(src, f"{item}.snap", "must be true or false", '"snap": false')
            rp.snap = spec["snap"]
        if "submesh" in spec:
            rp.submesh = str(spec["submesh"])
        raw.points.append(rp)

    fapu0 = doc.get("fapu0", {}) or {}
    if not isinstance(fapu0, dict):
        raise _fail(src, "fapu0", "expected an object", '{"MNS": 1.2}')
    for key, value in fapu0.items():
        name = str(key).upper().removesuffix("0")
        try:
            unit = Fapu(name)
        except ValueError:
            unit = None
        if unit is None or not unit.is_distance:
            raise _fail(src, f"fapu0.{key}", "unknown FAPU", "use IRISD, ES, ENS, MNS or MW")
        v = _finite_number(src, f"fapu0.{key}", value)
        if v <= 0:
            raise _fail(
                src, f"fapu0.{key}", f"{v} is not positive", "give the distance in mesh units"
            )
        raw.fapu0[unit] = v

    parts = doc.get("rigid_parts", []) or []
    if not isinstance(parts, list):
        raise _fail(src, "rigid_parts", "expected a list", "see docs/FDP.md")
    for i, part in enumerate(parts):
        item = f"rigid_parts[{i}]"
        if not isinstance(part, dict) or not isinstance(part.get("name"), str):
            raise _fail(src, item, "needs a name", '{"name": "left_eye", ...}')
        name = part["name"]
        item = f"rigid_parts[{i}] ({name})"
        if name not in RIGID_PART_NAMES:
            raise _fail(
                src, item, "unknown rigid part", f"use one of {', '.join(RIGID_PART_NAMES)}"
            )
        has_v, has_s = "vertices" in part, "submesh" in part
        if has_v == has_s:
            raise _fail(src, item, "needs exactly one of vertices / submesh", "see docs/FDP.md")
        rr = RawRigidPart(name=name, item=item)
        if has_v:
            verts = part["vertices"]
            if not isinstance(verts, list) or not all(
                isinstance(x, int) and not isinstance(x, bool) for x in verts
            ):
                raise _fail(
                    src, f"{item}.vertices", "must be a list of integers", "0-based indices"
                )
            rr.vertices = list(verts)
        else:
            rr.submesh = str(part["submesh"])
        if part.get("pivot") is not None:
            rr.pivot = _finite_triplet(src, f"{item}.pivot", part["pivot"])
        raw.rigid_parts.append(rr)

    if doc.get("head_pivot") is not None:
        raw.head_pivot = _finite_triplet(src, "head_pivot", doc["head_pivot"])
    raw.visemes = _parse_profiles(src, "visemes", doc.get("visemes"), 14)
    raw.expressions = _parse_profiles(src, "expressions", doc.get("expressions"), 6)
    raw.links = _parse_links(src, doc.get("links"))
    return raw


def _parse_factor(src: str, item: str, value: Any) -> tuple[float, float, float]:
    fix = f"give a number or [fx, fy, fz], each in [-{LINK_FACTOR_LIMIT:g}, {LINK_FACTOR_LIMIT:g}]"
    if isinstance(value, list):
        if len(value) != 3:
            raise _fail(src, item, f"expected [fx, fy, fz], got {value!r}", fix)
        factor = tuple(_finite_number(src, item, c) for c in value)
    else:
        v = _finite_number(src, item, value)
        factor = (v, v, v)
    fx, fy, fz = factor
    if not all(abs(c) <= LINK_FACTOR_LIMIT for c in factor):
        raise _fail(src, item, f"factor {value!r} is outside [-2, 2]", fix)
    return (fx, fy, fz)


def _parse_links(src: str, value: Any) -> dict[FeaturePoint, FdpLink]:
    """``{"2.10": {"follow": "2.1", "factor": 1.0}, ...}`` -> follower -> :class:`FdpLink`.

    Checks what needs no mesh: labels, factors, no self-links and no chains (see
    :func:`check_links`); whether the points are on the mesh is checked on resolution.
    """
    if value is None:
        return {}
    example = '{"2.10": {"follow": "2.1", "factor": 1.0}}'
    if not isinstance(value, dict):
        raise _fail(src, "links", "expected an object keyed by the following point", example)
    links: dict[FeaturePoint, FdpLink] = {}
    for label, spec in value.items():
        item = f"links.{label}"
        follower = _parse_fp(src, item, label)
        if not isinstance(spec, dict):
            raise _fail(src, item, f"expected an object, got {spec!r}", example)
        extra = set(spec) - {"follow", "factor", "comment"}
        if extra:
            raise _fail(src, f"{item}.{sorted(extra)[0]}", "unknown field", "remove it")
        if not isinstance(spec.get("follow"), str):
            raise _fail(src, f"{item}.follow", "missing or not a label", '"follow": "2.1"')
        leader = _parse_fp(src, f"{item}.follow", spec["follow"])
        factor = _parse_factor(src, f"{item}.factor", spec.get("factor", 1.0))
        if follower in links:
            raise _fail(src, item, f"feature point {follower} is linked twice", "keep one link")
        links[follower] = FdpLink(leader=leader, factor=factor)
    check_links(links, src)
    return dict(sorted(links.items()))


def check_links(links: dict[FeaturePoint, FdpLink], source: str) -> None:
    """FdpError for a point that follows itself or a leader that is itself a follower.

    Links are applied once, to the FAP rows of the leader (its own FAPs only), so a chain
    2.13 -> 2.11 -> 2.1 would silently not propagate; it is rejected instead.
    """
    for follower, link in links.items():
        item = f"links.{follower}"
        if link.leader == follower:
            raise _fail(source, item, f"feature point {follower} follows itself", "remove the link")
        if link.leader in links:
            upstream = links[link.leader].leader
            raise _fail(
                source,
                item,
                f"{follower} follows {link.leader}, which itself follows {upstream}; links are "
                "one level deep",
                f'make {follower} follow {upstream} directly ("follow": "{upstream}")',
            )


def link_factor_json(factor: tuple[float, float, float]) -> float | list[float]:
    """A factor as written in JSON: one number when the three axes agree."""
    if factor[0] == factor[1] == factor[2]:
        return round(float(factor[0]), 6)
    return [round(float(c), 6) for c in factor]


def dump_json(raw: RawFdp) -> str:
    """Serialise to ``facecast-fdp/1`` JSON text (points in feature-point order)."""
    doc: dict[str, Any] = {"format": FORMAT_ID}
    if raw.comment:
        doc["comment"] = raw.comment
    if raw.mesh:
        doc["mesh"] = raw.mesh
    points: dict[str, Any] = {}
    for p in sorted(raw.points, key=lambda q: q.fp):
        spec: dict[str, Any] = {}
        if p.vertex is not None:
            spec["vertex"] = int(p.vertex)
        else:
            assert p.position is not None
            spec["position"] = [round(float(c), 6) for c in p.position]
            if not p.snap:
                spec["snap"] = False
        if p.submesh is not None:
            spec["submesh"] = p.submesh
        if p.mask != (True, True, True):
            spec["mask"] = mask_text(p.mask)
        points[p.fp.label] = spec
    doc["points"] = points
    if raw.fapu0:
        doc["fapu0"] = {u.value: round(v, 6) for u, v in raw.fapu0.items()}
    if raw.rigid_parts:
        parts = []
        for rr in raw.rigid_parts:
            pd: dict[str, Any] = {"name": rr.name}
            if rr.vertices is not None:
                pd["vertices"] = [int(x) for x in rr.vertices]
            else:
                pd["submesh"] = rr.submesh
            if rr.pivot is not None:
                pd["pivot"] = [round(float(c), 6) for c in rr.pivot]
            parts.append(pd)
        doc["rigid_parts"] = parts
    if raw.head_pivot is not None:
        doc["head_pivot"] = [round(float(c), 6) for c in raw.head_pivot]
    if raw.visemes:
        doc["visemes"] = {str(k): {str(f): v for f, v in p.items()} for k, p in raw.visemes.items()}
    if raw.expressions:
        doc["expressions"] = {
            str(k): {str(f): v for f, v in p.items()} for k, p in raw.expressions.items()
        }
    if raw.links:
        doc["links"] = {
            fp.label: {"follow": link.leader.label, "factor": link_factor_json(link.factor)}
            for fp, link in sorted(raw.links.items())
        }
    return _render(doc)


def _render(doc: dict[str, Any]) -> str:
    """JSON with one feature point / rigid part / profile per line, for readable diffs."""

    def one(value: Any) -> str:
        return json.dumps(value, separators=(", ", ": "))

    lines = ["{"]
    keys = list(doc)
    for n, key in enumerate(keys):
        value = doc[key]
        comma = "," if n < len(keys) - 1 else ""
        if isinstance(value, dict) and value and all(isinstance(v, dict) for v in value.values()):
            lines.append(f"  {one(key)}: {{")
            items = list(value.items())
            for m, (k, v) in enumerate(items):
                lines.append(f"    {one(k)}: {one(v)}" + ("," if m < len(items) - 1 else ""))
            lines.append("  }" + comma)
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            lines.append(f"  {one(key)}: [")
            for m, v in enumerate(value):
                lines.append(f"    {one(v)}" + ("," if m < len(value) - 1 else ""))
            lines.append("  ]" + comma)
        else:
            lines.append(f"  {one(key)}: {one(value)}{comma}")
    lines.append("}")
    return "\n".join(lines) + "\n"


# -- Xface .fdp (XML) -----------------------------------------------------------------------------


def parse_xface(text: str, source: str) -> RawFdp:
    """Parse an Xface ``<xfdp>`` file (FAPU0, feature points, rigid binds, influences).

    The face mesh is taken to be the submesh that carries most ``<fdp>`` items; items on other
    submeshes (eyeballs, teeth) are the same FP's influence on a rigid part: they are kept in
    :attr:`RawFdp.influences` but do not define the point. Xface's ``fap`` attribute is 0-based
    and is converted to the 1-based FAP number. Bind pivots are stored negated by Xface
    (its renderer does translate(-p)·R·translate(+p)), so they are negated back here.
    """
    import xml.etree.ElementTree as ET

    src = source
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise FdpError(f"{src}:{exc.position[0]}: not valid XML ({exc})") from exc
    if root.tag != "xfdp":
        raise _fail(src, f"<{root.tag}>", "root element is not <xfdp>", "give an Xface .fdp file")
    raw = RawFdp(source=src, format="xface")

    fapu = root.find("head/fapu")
    if fapu is not None:
        for key, unit in _FAPU0_KEYS.items():
            if key in fapu.attrib:
                try:
                    v = float(fapu.attrib[key])
                except ValueError as exc:
                    raise _fail(src, f"<fapu {key}>", "not a number", "fix the header") from exc
                if not math.isfinite(v) or v <= 0:
                    raise _fail(src, f"<fapu {key}>", f"bad value {v}", "give a positive number")
                raw.fapu0[unit] = v

    for entity in root.iter("entity"):
        mesh_el = entity.find("mesh")
        if entity.get("alias") == "Rest" and mesh_el is not None:
            raw.mesh = mesh_el.get("file")
        if entity.get("alias") != "Rest":
            continue
        for bind in entity.iter("bind"):
            part = _XFACE_BIND_TO_PART.get(bind.get("item", ""))
            if part is None:
                continue  # Hair and the like move with the head
            pivot: tuple[float, float, float] | None = None
            if all(f"pivot{a}" in bind.attrib for a in "XYZ"):
                item = f"<bind item={bind.get('item')}>"
                px, py, pz = _finite_triplet(
                    src, item, [bind.attrib["pivotX"], bind.attrib["pivotY"], bind.attrib["pivotZ"]]
                )
                pivot = (-px, -py, -pz)
            raw.rigid_parts.append(
                RawRigidPart(
                    name=part, submesh=bind.get("submesh"), pivot=pivot, item=f"bind {part}"
                )
            )

    items = list(root.iter("fdp"))
    counts: dict[str, int] = {}
    for el in items:
        counts[el.get("affects", "")] = counts.get(el.get("affects", ""), 0) + 1
    face_submesh = max(counts, key=lambda k: counts[k]) if counts else ""
    for n, el in enumerate(items):
        label = el.get("name", "")
        item = f"<fdp name={label!r}> #{n + 1}"
        fpt = _parse_fp(src, item, label)
        try:
            control = int(el.get("index", ""))
        except ValueError as exc:
            raise _fail(src, item, "index is not an integer", "fix the index attribute") from exc
        indices_el = el.find("indices")
        try:
            indices = (
                [int(t) for t in (indices_el.text or "").split()] if indices_el is not None else []
            )
        except ValueError as exc:
            raise _fail(
                src,
                f"{item} <indices>",
                "indices are not integers",
                "write 0-based vertex indices separated by spaces",
            ) from exc
        faps: list[tuple[int, str, float]] = []
        for inf in el.iter("influence"):
            try:
                number = int(inf.get("fap", "")) + 1  # Xface counts FAPs from 0
                weight = float(inf.get("weight", "1"))
            except ValueError as exc:
                raise _fail(src, item, "bad <influence>", "fap must be an integer") from exc
            if not 1 <= number <= NUM_FAPS or not math.isfinite(weight):
                raise _fail(src, item, f"influence fap={number - 1} out of range", "use 0..67")
            faps.append((number, inf.get("type", ""), weight))
        submesh = el.get("affects", "")
        raw.influences.append(XfaceInfluence(fpt, submesh, control, indices, faps))
        if submesh == face_submesh:
            raw.points.append(RawPoint(fp=fpt, vertex=control, submesh=submesh, item=item))
        else:
            raw.warnings.append(
                f"{src}: {item}: on submesh {submesh!r}, not the face {face_submesh!r}: "
                "kept as an influence only"
            )
    return raw


# -- old Greta *_FDPs.txt --------------------------------------------------------------------------

# ASCII digits, bounded: ``\d+`` admits any Unicode digit and numbers int() refuses to convert.
_GROUP_LINE = re.compile(r"^GROUP\s+([0-9]{1,6})\s+([0-9]{1,6})\s*$")
_SECTION_LINE = re.compile(r"^#GROUP\s+([0-9]{1,6})\s*$")


def parse_greta(text: str, source: str) -> RawFdp:
    """Parse an old-Greta FDP text file (``#START`` ... ``END`` then ``#GROUP g`` sections).

    Rows are ``x y z #v`` (commas allowed). ``#v`` is a 0-based vertex and wins over the written
    coordinates, exactly as Greta's reader does: in ``greta_FDPs.txt`` the coordinates from
    group 8 on are shifted two rows against the refs, so only the refs are trustworthy. ``#-1``
    means "use the coordinates" (snapped to the nearest vertex later). Placeholders are skipped
    with a warning: ``#-1`` rows at (0, 0, 0), vertex 0 refs, and a vertex already used by an
    earlier row (Greta pads unknown points by repeating one vertex).
    The header may list fewer groups than Greta's 10 (``greta_FDPs.txt`` has 9).
    """
    src = source
    lines = text.splitlines()
    raw = RawFdp(source=src, format="greta")
    declared: dict[int, int] = {}
    i = 0
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i >= len(lines) or lines[i].strip() != "#START":
        raise FdpError(f"{src}:{i + 1}: expected '#START' (old-Greta FDP header)")
    i += 1
    while i < len(lines) and lines[i].strip() != "END":
        line = lines[i].strip()
        if line:
            m = _GROUP_LINE.match(line)
            if not m:
                raise FdpError(
                    f"{src}:{i + 1}: expected 'GROUP <g> <count>' or 'END', got {line!r}"
                )
            declared[int(m.group(1))] = int(m.group(2))
        i += 1
    if i >= len(lines):
        raise FdpError(f"{src}: missing 'END' after the GROUP header lines")
    i += 1

    seen_vertices: dict[int, str] = {}
    group: int | None = None
    row = 0
    for lineno in range(i + 1, len(lines) + 1):
        line = lines[lineno - 1].strip()
        if not line:
            continue
        m = _SECTION_LINE.match(line)
        if m:
            group, row = int(m.group(1)), 0
            if group not in declared:
                raise FdpError(
                    f"{src}:{lineno}: section #GROUP {group} is not declared in the header"
                )
            continue
        if group is None:
            raise FdpError(f"{src}:{lineno}: data row before any '#GROUP g' line")
        row += 1
        if row > declared[group]:
            raise FdpError(
                f"{src}:{lineno}: group {group} has more rows than the {declared[group]} declared"
            )
        data, sep, ref_text = line.partition("#")
        if not sep:
            raise FdpError(f"{src}:{lineno}: expected 'x y z #vertex', got {line!r}")
        fields = data.replace(",", " ").split()
        try:
            values = [float(t) for t in fields]
            ref = int(ref_text.strip())
        except ValueError as exc:
            raise FdpError(f"{src}:{lineno}: expected 'x y z #vertex', got {line!r}") from exc
        if len(values) != 3:
            raise FdpError(f"{src}:{lineno}: expected 'x y z #vertex', got {line!r}")
        if not all(math.isfinite(c) for c in values):
            raise FdpError(f"{src}:{lineno}: non-finite coordinate in {line!r}; give numbers")
        coords = (values[0], values[1], values[2])
        label = f"{group}.{row}"
        try:
            fpt = FeaturePoint.parse(label)
        except TableError as exc:
            raise FdpError(f"{src}:{lineno}: row {row} of group {group}: {exc}") from exc
        item = f"line {lineno} (FP {label})"
        if ref == -1:
            if coords == (0.0, 0.0, 0.0):
                raw.warnings.append(f"{src}: {item}: placeholder (0, 0, 0) skipped")
                continue
            raw.points.append(RawPoint(fp=fpt, position=coords, item=item))
            continue
        if ref < -1:
            raise FdpError(f"{src}:{lineno}: vertex ref #{ref} is negative (use #-1 or 0..V-1)")
        if ref == 0:
            raw.warnings.append(f"{src}: {item}: placeholder vertex #0 skipped")
            continue
        if ref in seen_vertices:
            raw.warnings.append(
                f"{src}: {item}: vertex #{ref} already used by FP {seen_vertices[ref]}; "
                "placeholder skipped"
            )
            continue
        seen_vertices[ref] = label
        raw.points.append(RawPoint(fp=fpt, vertex=ref, item=item))
    for g, n in declared.items():
        if n and not any(p.fp.group == g for p in raw.points):
            raw.warnings.append(f"{src}: group {g}: no usable rows")
    return raw


# -- detection -------------------------------------------------------------------------------------


def sniff_format(text: str) -> str:
    """``"json"``, ``"xface"`` or ``"greta"`` from the file content (not its name)."""
    head = text.lstrip("\ufeff \t\r\n")
    if head.startswith("{"):
        return "json"
    if head.startswith("<") and "<xfdp" in text[:4096]:
        return "xface"
    if head.startswith("#START"):
        return "greta"
    raise FdpError(
        "not a recognised FDP file (expected facecast-fdp/1 JSON, Xface <xfdp> XML "
        "or an old-Greta '#START' text file)"
    )


def parse_fdp_file(path: str | Path) -> RawFdp:
    """Read and parse any supported FDP file, chosen by content. Needs no mesh."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError as exc:
        raise FdpError(f"{p}: no such FDP file") from exc
    except IsADirectoryError as exc:
        raise FdpError(
            f"{p}: is a directory, not an FDP file; give the FDP file inside it"
        ) from exc
    except UnicodeDecodeError as exc:
        raise FdpError(f"{p}: not a text file ({exc.reason} at byte {exc.start})") from exc
    try:
        kind = sniff_format(text)
    except FdpError as exc:
        raise FdpError(f"{p}: {exc}") from exc
    if kind == "json":
        return parse_json(text, str(p))
    if kind == "xface":
        return parse_xface(text, str(p))
    return parse_greta(text, str(p))
