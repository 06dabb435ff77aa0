"""The ``facecast-fdp/1`` JSON format (docs/FDP.md): :func:`parse_json` and :func:`dump_json`.

facecast's own FDP file, and the only format with links (a rigid jaw). Every error names the file,
the item (``points.2.1.mask``) and what to write instead. :func:`dump_json` writes one feature
point, rigid part or profile per line, so that diffs of FDP files stay readable.
"""

from __future__ import annotations

import json
from typing import Any

from protocol.faps import NUM_FAPS, Fapu
from protocol.feature_points import FeaturePoint
from server.core.fdp.raw import (
    LINK_FACTOR_LIMIT,
    MAX_PROFILE_VALUE,
    RIGID_PART_NAMES,
    FdpLink,
    RawFdp,
    RawPoint,
    RawRigidPart,
    check_links,
    fdp_error,
    finite_number,
    finite_triplet,
    mask_text,
    parse_label,
    parse_mask,
)
from server.errors import FdpError

FORMAT_ID = "facecast-fdp/1"

_TOP_LEVEL_FIELDS = frozenset(
    {
        "format", "comment", "mesh", "points", "fapu0", "rigid_parts", "head_pivot",
        "visemes", "expressions", "links", "auto",
    }
)  # fmt: skip
_POINT_FIELDS = frozenset(
    {"vertex", "position", "mask", "snap", "submesh", "comment", "confidence"}
)


def parse_json(text: str, source: str) -> RawFdp:
    """Parse a ``facecast-fdp/1`` JSON document (see docs/FDP.md)."""
    src = source
    doc = _decode(text, src)
    raw = RawFdp(source=src, format=FORMAT_ID)
    comment = doc.get("comment")
    if comment is not None and not isinstance(comment, str):
        raise fdp_error(src, "comment", "must be a string", "write the comment as one string")
    raw.comment = comment
    mesh = doc.get("mesh")
    if mesh is not None and not isinstance(mesh, str):
        raise fdp_error(src, "mesh", "must be a file name", 'e.g. "mesh": "head.obj"')
    raw.mesh = mesh
    raw.points = _parse_points(src, doc.get("points", {}))
    raw.fapu0 = _parse_fapu0(src, doc.get("fapu0", {}) or {})
    raw.rigid_parts = _parse_rigid_parts(src, doc.get("rigid_parts", []) or [])
    if doc.get("head_pivot") is not None:
        raw.head_pivot = finite_triplet(src, "head_pivot", doc["head_pivot"])
    raw.visemes = _parse_profiles(src, "visemes", doc.get("visemes"), 14)
    raw.expressions = _parse_profiles(src, "expressions", doc.get("expressions"), 6)
    raw.links = _parse_links(src, doc.get("links"))
    auto = doc.get("auto")
    if auto is not None and not isinstance(auto, dict):
        raise fdp_error(
            src, "auto", "must be an object", "leave it as fdp auto wrote it, or remove it"
        )
    raw.auto = auto
    return raw


def _decode(text: str, src: str) -> dict[str, Any]:
    """The top-level object of a ``facecast-fdp/1`` document, its format and fields checked."""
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
        raise fdp_error(src, "top level", "expected a JSON object", "see docs/FDP.md")
    if doc.get("format") != FORMAT_ID:
        raise fdp_error(src, "format", f"is {doc.get('format')!r}", f'set "format": "{FORMAT_ID}"')
    unknown = sorted(set(doc) - _TOP_LEVEL_FIELDS)
    if unknown:
        known = ", ".join(sorted(_TOP_LEVEL_FIELDS))
        raise fdp_error(src, unknown[0], "unknown field", f"remove it (known: {known})")
    return doc


def _parse_points(src: str, points: Any) -> list[RawPoint]:
    if not isinstance(points, dict):
        raise fdp_error(
            src, "points", "expected an object keyed by feature point", 'e.g. {"2.1": ..}'
        )
    return [_parse_point(src, label, spec) for label, spec in points.items()]


def _parse_point(src: str, label: str, spec: Any) -> RawPoint:
    """``"2.1": {"vertex": 152, "mask": "y"}`` (or ``"position"``, ``"snap"``, ``"submesh"``)."""
    item = f"points.{label}"
    fpt = parse_label(src, item, label)
    if not isinstance(spec, dict):
        raise fdp_error(src, item, f"expected an object, got {spec!r}", '{"vertex": 152}')
    extra = set(spec) - _POINT_FIELDS
    if extra:
        raise fdp_error(src, f"{item}.{sorted(extra)[0]}", "unknown field", "remove it")
    has_v, has_p = "vertex" in spec, "position" in spec
    if has_v == has_p:
        raise fdp_error(src, item, "needs exactly one of vertex / position", '{"vertex": 152}')
    rp = RawPoint(fp=fpt, item=item)
    if has_v:
        v = spec["vertex"]
        if isinstance(v, bool) or not isinstance(v, int):
            raise fdp_error(
                src, f"{item}.vertex", f"{v!r} is not an integer", "give a 0-based index"
            )
        rp.vertex = v
    else:
        rp.position = finite_triplet(src, f"{item}.position", spec["position"])
    if "mask" in spec:
        rp.mask = parse_mask(src, f"{item}.mask", spec["mask"])
    if "snap" in spec:
        if not isinstance(spec["snap"], bool):
            raise fdp_error(src, f"{item}.snap", "must be true or false", '"snap": false')
        rp.snap = spec["snap"]
    if "submesh" in spec:
        rp.submesh = str(spec["submesh"])
    if "confidence" in spec:
        value = finite_number(src, f"{item}.confidence", spec["confidence"])
        if not 0.0 <= value <= 1.0:
            raise fdp_error(src, f"{item}.confidence", f"{value} is outside 0..1", "give 0..1")
        rp.confidence = value
    return rp


def _parse_fapu0(src: str, fapu0: Any) -> dict[Fapu, float]:
    """``{"MNS": 1.2, "ES0": 6.3}``: positive FAPU0 distances in mesh units."""
    if not isinstance(fapu0, dict):
        raise fdp_error(src, "fapu0", "expected an object", '{"MNS": 1.2}')
    out: dict[Fapu, float] = {}
    for key, value in fapu0.items():
        name = str(key).upper().removesuffix("0")
        try:
            unit = Fapu(name)
        except ValueError:
            unit = None
        if unit is None or not unit.is_distance:
            raise fdp_error(src, f"fapu0.{key}", "unknown FAPU", "use IRISD, ES, ENS, MNS or MW")
        v = finite_number(src, f"fapu0.{key}", value)
        if v <= 0:
            raise fdp_error(
                src, f"fapu0.{key}", f"{v} is not positive", "give the distance in mesh units"
            )
        out[unit] = v
    return out


def _parse_rigid_parts(src: str, parts: Any) -> list[RawRigidPart]:
    if not isinstance(parts, list):
        raise fdp_error(src, "rigid_parts", "expected a list", "see docs/FDP.md")
    return [_parse_rigid_part(src, i, part) for i, part in enumerate(parts)]


def _parse_rigid_part(src: str, i: int, part: Any) -> RawRigidPart:
    """``{"name": "left_eye", "vertices": [...] | "submesh": "LeftEye", "pivot": [x, y, z]}``."""
    item = f"rigid_parts[{i}]"
    if not isinstance(part, dict) or not isinstance(part.get("name"), str):
        raise fdp_error(src, item, "needs a name", '{"name": "left_eye", ...}')
    name = part["name"]
    item = f"rigid_parts[{i}] ({name})"
    if name not in RIGID_PART_NAMES:
        raise fdp_error(
            src, item, "unknown rigid part", f"use one of {', '.join(RIGID_PART_NAMES)}"
        )
    has_v, has_s = "vertices" in part, "submesh" in part
    if has_v == has_s:
        raise fdp_error(src, item, "needs exactly one of vertices / submesh", "see docs/FDP.md")
    rr = RawRigidPart(name=name, item=item)
    if has_v:
        verts = part["vertices"]
        if not isinstance(verts, list) or not all(
            isinstance(x, int) and not isinstance(x, bool) for x in verts
        ):
            raise fdp_error(
                src, f"{item}.vertices", "must be a list of integers", "0-based indices"
            )
        rr.vertices = list(verts)
    else:
        rr.submesh = str(part["submesh"])
    if part.get("pivot") is not None:
        rr.pivot = finite_triplet(src, f"{item}.pivot", part["pivot"])
    return rr


def _is_small_decimal(text: Any) -> bool:
    """A short ASCII digit string: ``str.isdigit`` alone admits "²", which int() refuses."""
    t = str(text)
    return 0 < len(t) <= 6 and t.isascii() and t.isdigit()


def _parse_profiles(src: str, key: str, value: Any, max_id: int) -> dict[int, dict[int, float]]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise fdp_error(src, key, "expected an object {id: {fap: value}}", "see docs/FDP.md")
    out: dict[int, dict[int, float]] = {}
    for ident, faps in value.items():
        item = f"{key}.{ident}"
        if not _is_small_decimal(ident) or not 0 <= int(ident) <= max_id:
            raise fdp_error(src, item, f"unknown id {ident!r}", f"use 0..{max_id}")
        if not isinstance(faps, dict):
            raise fdp_error(src, item, "expected {fap number: value}", "see docs/FDP.md")
        profile: dict[int, float] = {}
        for fap_key, v in faps.items():
            sub = f"{item}.{fap_key}"
            if not _is_small_decimal(fap_key) or not 3 <= int(fap_key) <= NUM_FAPS:
                raise fdp_error(src, sub, f"FAP {fap_key!r} is not a low-level FAP", "use 3..68")
            profile[int(fap_key)] = finite_number(src, sub, v, MAX_PROFILE_VALUE)
        out[int(ident)] = profile
    return out


def _parse_factor(src: str, item: str, value: Any) -> tuple[float, float, float]:
    fix = f"give a number or [fx, fy, fz], each in [-{LINK_FACTOR_LIMIT:g}, {LINK_FACTOR_LIMIT:g}]"
    if isinstance(value, list):
        if len(value) != 3:
            raise fdp_error(src, item, f"expected [fx, fy, fz], got {value!r}", fix)
        factor = tuple(finite_number(src, item, c) for c in value)
    else:
        v = finite_number(src, item, value)
        factor = (v, v, v)
    fx, fy, fz = factor
    if not all(abs(c) <= LINK_FACTOR_LIMIT for c in factor):
        raise fdp_error(src, item, f"factor {value!r} is outside [-2, 2]", fix)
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
        raise fdp_error(src, "links", "expected an object keyed by the following point", example)
    links: dict[FeaturePoint, FdpLink] = {}
    for label, spec in value.items():
        item = f"links.{label}"
        follower = parse_label(src, item, label)
        if not isinstance(spec, dict):
            raise fdp_error(src, item, f"expected an object, got {spec!r}", example)
        extra = set(spec) - {"follow", "factor", "comment"}
        if extra:
            raise fdp_error(src, f"{item}.{sorted(extra)[0]}", "unknown field", "remove it")
        if not isinstance(spec.get("follow"), str):
            raise fdp_error(src, f"{item}.follow", "missing or not a label", '"follow": "2.1"')
        leader = parse_label(src, f"{item}.follow", spec["follow"])
        factor = _parse_factor(src, f"{item}.factor", spec.get("factor", 1.0))
        if follower in links:
            raise fdp_error(src, item, f"feature point {follower} is linked twice", "keep one link")
        links[follower] = FdpLink(leader=leader, factor=factor)
    check_links(links, src)
    return dict(sorted(links.items()))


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
        if p.confidence is not None:
            spec["confidence"] = round(float(p.confidence), 3)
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
    if raw.auto:
        doc["auto"] = raw.auto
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
