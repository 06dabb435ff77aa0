"""An FDP file's content before it is tied to a mesh: :class:`RawFdp` and its parts.

Every importer (:mod:`server.core.fdp.facecast_json`, :mod:`server.core.fdp.xface`,
:mod:`server.core.fdp.greta`) produces a :class:`RawFdp`; :func:`server.core.fdp.model.resolve_fdp`
ties it to a mesh. The helpers here build the importers' error messages, which name the file, the
item and what to fix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from protocol.errors import TableError
from protocol.faps import Fapu
from protocol.feature_points import FeaturePoint
from server.errors import FdpError

#: Rigid part names the deformation understands.
RIGID_PART_NAMES: tuple[str, ...] = (
    "left_eye",
    "right_eye",
    "upper_teeth",
    "lower_teeth",
    "tongue",
)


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
    confidence: float | None = None
    """How sure an automatic tagger was of this point, 0-1 (``fdp auto``); None: given by hand."""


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
    auto: dict[str, Any] | None = None
    """What ``fdp auto`` recorded (``facecast-fdp/1`` only): the tool, the eyeballs it found or
    that there are none, the opened mesh it wrote; informative, kept as written."""


# -- what every importer reports ------------------------------------------------------------------


def fdp_error(src: str, item: str, problem: str, fix: str) -> FdpError:
    """``src: item: problem; fix``: the shape of every FDP file error."""
    return FdpError(f"{src}: {item}: {problem}; {fix}")


def parse_label(src: str, item: str, label: str) -> FeaturePoint:
    """The feature point of ``label`` (e.g. ``"2.1"``), or an :class:`FdpError` about ``item``."""
    try:
        return FeaturePoint.parse(label)
    except TableError as exc:
        raise fdp_error(
            src, item, str(exc), "use a label from the MPEG-4 list (docs/FDP.md)"
        ) from exc


MAX_MESH_VALUE = 1e9
"""Largest magnitude a coordinate or distance of an FDP file may have, in mesh units.

No face is a billion units across, whatever its unit; larger values are a broken file, and
they would overflow later (a deformation of 1e308 x a FAP value is infinite, which the codecs
then refuse on every frame). Whether a value is plausible for its own mesh is checked when
the FDP is resolved against the mesh (:func:`server.core.fdp.model.resolve_fdp`)."""

MAX_PROFILE_VALUE = float(2**20)
"""Largest magnitude of a FAP value in a viseme or expression profile (the protocol's bound on
FAP values, :data:`protocol.limits.MAX_FAP_VALUE`)."""


def finite_triplet(src: str, item: str, value: Any) -> tuple[float, float, float]:
    """``[x, y, z]`` as three finite floats within :data:`MAX_MESH_VALUE`, or an
    :class:`FdpError` about ``item``."""
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise fdp_error(src, item, f"expected [x, y, z], got {value!r}", "give three numbers")
    try:
        x, y, z = (float(c) for c in value)
    except (TypeError, ValueError) as exc:
        raise fdp_error(src, item, f"not numbers: {value!r}", "give three numbers") from exc
    if not all(math.isfinite(c) for c in (x, y, z)):
        raise fdp_error(src, item, f"non-finite coordinate {value!r}", "give finite numbers")
    if not all(abs(c) <= MAX_MESH_VALUE for c in (x, y, z)):
        raise fdp_error(
            src,
            item,
            f"coordinate {value!r} is beyond ±{MAX_MESH_VALUE:g}",
            "give the point in the mesh's own units",
        )
    return (x, y, z)


def finite_number(src: str, item: str, value: Any, limit: float = MAX_MESH_VALUE) -> float:
    """A finite JSON number (not a bool) within ±``limit`` as a float, or an
    :class:`FdpError` about ``item``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise fdp_error(src, item, f"expected a number, got {value!r}", "give a number")
    v = float(value)
    if not math.isfinite(v):
        raise fdp_error(src, item, f"non-finite value {value!r}", "give a finite number")
    if abs(v) > limit:
        raise fdp_error(src, item, f"{value!r} is beyond ±{limit:g}", "give a plausible value")
    return v


def parse_mask(src: str, item: str, text: Any) -> tuple[bool, bool, bool]:
    """Parse an axis mask such as ``"xyz"``, ``"y"`` or ``"xz"`` into (x, y, z) flags."""
    if (
        not isinstance(text, str)
        or not text
        or set(text) - set("xyz")
        or len(set(text)) != len(text)
    ):
        raise fdp_error(
            src,
            item,
            f"bad mask {text!r}",
            'use a non-empty combination of the letters x, y, z such as "xyz" or "y"',
        )
    return ("x" in text, "y" in text, "z" in text)


def mask_text(mask: tuple[bool, bool, bool]) -> str:
    """The (x, y, z) flags as mask text (``"xyz"``, ``"y"``): the inverse of :func:`parse_mask`."""
    return "".join(c for c, on in zip("xyz", mask, strict=True) if on)


def check_links(links: dict[FeaturePoint, FdpLink], source: str) -> None:
    """FdpError for a point that follows itself or a leader that is itself a follower.

    Links are applied once, to the FAP rows of the leader (its own FAPs only), so a chain
    2.13 -> 2.11 -> 2.1 would silently not propagate; it is rejected instead.
    """
    for follower, link in links.items():
        item = f"links.{follower}"
        if link.leader == follower:
            raise fdp_error(
                source, item, f"feature point {follower} follows itself", "remove the link"
            )
        if link.leader in links:
            upstream = links[link.leader].leader
            raise fdp_error(
                source,
                item,
                f"{follower} follows {link.leader}, which itself follows {upstream}; links are "
                "one level deep",
                f'make {follower} follow {upstream} directly ("follow": "{upstream}")',
            )
