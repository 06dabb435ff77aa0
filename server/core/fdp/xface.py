"""Xface ``.fdp`` files (XML, root ``<xfdp>``): :func:`parse_xface`.

What Xface writes (docs/ALGORITHM.md §10.5): a FAPU0 header (``<head><fapu ES0= ...>``),
``<fdp affects= index= name=>`` items whose ``index`` is a vertex of the named submesh,
``<influence fap=>`` with **0-based** FAP numbers, and ``<bind item= submesh= pivotX..>`` with the
pivot stored negated. The influence areas are kept for reference; facecast deforms with its own
weights, not Xface's raised cosines.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

from protocol.faps import NUM_FAPS, Fapu
from server.core.fdp.raw import (
    MAX_MESH_VALUE,
    RawFdp,
    RawPoint,
    RawRigidPart,
    XfaceInfluence,
    fdp_error,
    finite_triplet,
    parse_label,
)
from server.errors import FdpError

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


def parse_xface(text: str, source: str) -> RawFdp:
    """Parse an Xface ``<xfdp>`` file (FAPU0, feature points, rigid binds, influences).

    The face mesh is taken to be the submesh that carries most ``<fdp>`` items; items on other
    submeshes (eyeballs, teeth) are the same FP's influence on a rigid part: they are kept in
    :attr:`RawFdp.influences` but do not define the point. Xface's ``fap`` attribute is 0-based
    and is converted to the 1-based FAP number. Bind pivots are stored negated by Xface
    (its renderer does translate(-p)·R·translate(+p)), so they are negated back here.
    """
    src = source
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise FdpError(f"{src}:{exc.position[0]}: not valid XML ({exc})") from exc
    if root.tag != "xfdp":
        raise fdp_error(
            src, f"<{root.tag}>", "root element is not <xfdp>", "give an Xface .fdp file"
        )
    raw = RawFdp(source=src, format="xface")
    _read_fapu0(src, root, raw)
    _read_rest_entity(src, root, raw)
    _read_items(src, root, raw)
    return raw


def _read_fapu0(src: str, root: ET.Element, raw: RawFdp) -> None:
    """``<head><fapu ES0= IRISD0= ENS0= MNS0= MW0=>`` into ``raw.fapu0`` (mesh units)."""
    fapu = root.find("head/fapu")
    if fapu is None:
        return
    for key, unit in _FAPU0_KEYS.items():
        if key in fapu.attrib:
            try:
                v = float(fapu.attrib[key])
            except ValueError as exc:
                raise fdp_error(src, f"<fapu {key}>", "not a number", "fix the header") from exc
            if not math.isfinite(v) or not 0 < v <= MAX_MESH_VALUE:
                raise fdp_error(
                    src, f"<fapu {key}>", f"bad value {v}", "give a positive distance in mesh units"
                )
            raw.fapu0[unit] = v


def _read_rest_entity(src: str, root: ET.Element, raw: RawFdp) -> None:
    """The neutral (``Rest``) entity: its mesh file, and its binds as rigid parts."""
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
                px, py, pz = finite_triplet(
                    src, item, [bind.attrib["pivotX"], bind.attrib["pivotY"], bind.attrib["pivotZ"]]
                )
                pivot = (-px, -py, -pz)
            raw.rigid_parts.append(
                RawRigidPart(
                    name=part, submesh=bind.get("submesh"), pivot=pivot, item=f"bind {part}"
                )
            )


def _read_items(src: str, root: ET.Element, raw: RawFdp) -> None:
    """Every ``<fdp>`` item as an influence, and those on the face submesh as points."""
    items = list(root.iter("fdp"))
    counts: dict[str, int] = {}
    for el in items:
        counts[el.get("affects", "")] = counts.get(el.get("affects", ""), 0) + 1
    face_submesh = max(counts, key=lambda k: counts[k]) if counts else ""
    for n, el in enumerate(items):
        item = f"<fdp name={el.get('name', '')!r}> #{n + 1}"
        influence = _parse_item(src, item, el)
        raw.influences.append(influence)
        if influence.submesh == face_submesh:
            raw.points.append(
                RawPoint(
                    fp=influence.fp,
                    vertex=influence.control_vertex,
                    submesh=influence.submesh,
                    item=item,
                )
            )
        else:
            raw.warnings.append(
                f"{src}: {item}: on submesh {influence.submesh!r}, not the face "
                f"{face_submesh!r}: kept as an influence only"
            )


def _parse_item(src: str, item: str, el: ET.Element) -> XfaceInfluence:
    """One ``<fdp name= index= affects=>`` with its ``<indices>`` and ``<influence>`` children."""
    fpt = parse_label(src, item, el.get("name", ""))
    try:
        control = int(el.get("index", ""))
    except ValueError as exc:
        raise fdp_error(src, item, "index is not an integer", "fix the index attribute") from exc
    indices_el = el.find("indices")
    try:
        indices = (
            [int(t) for t in (indices_el.text or "").split()] if indices_el is not None else []
        )
    except ValueError as exc:
        raise fdp_error(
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
            raise fdp_error(src, item, "bad <influence>", "fap must be an integer") from exc
        if not 1 <= number <= NUM_FAPS or not math.isfinite(weight):
            raise fdp_error(src, item, f"influence fap={number - 1} out of range", "use 0..67")
        faps.append((number, inf.get("type", ""), weight))
    return XfaceInfluence(fpt, el.get("affects", ""), control, indices, faps)
