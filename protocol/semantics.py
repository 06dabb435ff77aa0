"""FAP semantics: what each low-level FAP does to the feature points, in FAPU.

The MPEG-4 **standard** semantics moves one feature point along one axis per FAP
(``protocol.faps``: FAP 3 open_jaw moves 2.1 down by value × MNS). A **calibrated** semantics is
a linear map from the 66 low-level FAPs to 3-D displacements of many feature points, fitted on
real takes (``facecast calibrate``, docs/TRACKING.md §10): each FAP is a small motion pattern,
as a performer's face makes it. Both are the same data here: for feature point p, axis a and
FAP n, a coefficient c such that p moves by ``c × value(n) × FAPU(n)`` along a, where FAPU(n)
is the unit of FAP n on the face that plays it (docs/ALGORITHM.md §10.2). Expressed in FAPU,
a semantics transfers to any face, as the standard does.

Both ends must agree on it: the server folds it into every face's FAP matrix
(``server.core.operator.fap_matrix``) and says which is in force in ``mesh_info.semantics``;
a tracker chooses the FAPs whose deformation under it best matches what it saw. The file format
``facecast-semantics/1`` (JSON)::

    {"format": "facecast-semantics/1", "name": "calibrated", "complete_rows": true,
     "provenance": {...free-form: takes, fit, parameters...},
     "points": {"2.1": {"3": [0.0, -0.52, -0.02], "14": [0.0, 0.0, 0.9]}, ...}}

``points[p][n]`` is the (x, y, z) coefficient vector of FAP n at point p (face axes,
docs/ALGORITHM.md §10.1). With ``complete_rows`` the listed points' rows are their whole motion,
so a face's FDP links (a follower point moving with its leader, docs/FDP.md) apply only to
points the semantics does not list; the standard semantics has ``complete_rows`` false (links
always apply, as before calibrated semantics existed). Points a semantics does not list keep
the standard rows.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.errors import ProtocolError
from protocol.faps import FAPS, NUM_FAPS, Fapu, Motion
from protocol.feature_points import FeaturePoint
from protocol.files import os_error_reason
from protocol.limits import SESSION_RE

FORMAT = "facecast-semantics/1"
STANDARD = "standard"
"""The name of the standard one-axis semantics."""
CALIBRATED = "calibrated"
"""The name under which the shipped calibrated semantics is asked for (``--semantics``)."""
DEFAULT_FILE = "semantics_calibrated.json"
"""The shipped calibrated semantics (package data of ``protocol``)."""
MAX_COEFFICIENT = 100.0
"""Largest |coefficient| a file may hold (a point moving 100 FAPU per FAPU is a broken fit)."""

Array = NDArray[np.float64]


class SemanticsError(ProtocolError, ValueError):
    """A semantics file or name is not valid; the message says what to fix."""


TRANSLATION_FAPS: tuple[int, ...] = tuple(
    f.number for f in FAPS if f.motion is Motion.TRANSLATION and f.feature_point is not None
)
"""FAP numbers a semantics may give coefficients for (translations of feature points)."""


@dataclass(frozen=True, slots=True, eq=False)
class FapSemantics:
    """A FAP semantics (module doc).

    Attributes:
        name: 1..64 characters of ``[A-Za-z0-9_.-]``, what ``mesh_info.semantics`` says.
        points: the P feature points with rows, in row order of ``coefficients``.
        coefficients: (P, 3, 68) float64: displacement of point p along axis a per unit of
            FAP n (index n - 1), in FAPU of FAP n; zero for FAPs that are not translations.
        complete_rows: the rows are the points' whole motion (FDP links do not add to them).
        provenance: how it was made (free-form JSON object).
    """

    name: str
    points: tuple[FeaturePoint, ...]
    coefficients: Array
    complete_rows: bool
    provenance: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not SESSION_RE.fullmatch(self.name):
            raise SemanticsError(
                f"semantics name {self.name!r}: use 1..64 characters of [A-Za-z0-9_.-]"
            )
        coef = np.asarray(self.coefficients, dtype=np.float64)
        if coef.shape != (len(self.points), 3, NUM_FAPS):
            raise SemanticsError(
                f"semantics {self.name}: coefficients {coef.shape}, expected "
                f"({len(self.points)}, 3, {NUM_FAPS})"
            )
        if len(set(self.points)) != len(self.points):
            raise SemanticsError(f"semantics {self.name}: a feature point is listed twice")
        coef = coef.copy()
        coef.flags.writeable = False
        object.__setattr__(self, "coefficients", coef)

    @property
    def is_standard(self) -> bool:
        return self.name == STANDARD

    def row_of(self, point: FeaturePoint) -> Array | None:
        """(3, 68) coefficients of ``point``, or None when the semantics does not list it."""
        if point not in self.points:
            return None
        row: Array = self.coefficients[self.points.index(point)]
        return row


def _standard_coefficients() -> tuple[tuple[FeaturePoint, ...], Array]:
    points = sorted(
        {f.feature_point for f in FAPS if f.number in TRANSLATION_FAPS and f.feature_point},
        key=_key,
    )
    pos = {p: i for i, p in enumerate(points)}
    coef = np.zeros((len(points), 3, NUM_FAPS))
    for f in FAPS:
        if f.number in TRANSLATION_FAPS and f.axis is not None and f.feature_point is not None:
            coef[pos[f.feature_point], int(f.axis), f.index] = float(f.sign)
    return tuple(points), coef


def _key(point: FeaturePoint | None) -> tuple[int, int]:
    assert point is not None
    return (point.group, point.index)


@cache
def standard_semantics() -> FapSemantics:
    """The MPEG-4 semantics: FAP n moves its feature point along its axis by sign × FAPU."""
    points, coef = _standard_coefficients()
    return FapSemantics(
        STANDARD,
        points,
        coef,
        complete_rows=False,
        provenance={"source": "ISO/IEC 14496-2 FAP table (protocol/faps.py)"},
    )


def fap_units(fapu: Mapping[Fapu, float]) -> Array:
    """(68,) the unit of each FAP on a face (``fapu`` holds FAPU0 / 1024), NaN where the face
    has no such unit or the FAP is not a translation (its columns stay zero)."""
    out = np.full(NUM_FAPS, np.nan)
    for f in FAPS:
        if f.number in TRANSLATION_FAPS and f.fapu in fapu:
            out[f.index] = float(fapu[f.fapu])
    return out


Link = tuple[FeaturePoint, tuple[float, float, float]]
"""A follower's (leader, per-axis factor) pair: an FDP link (docs/FDP.md)."""


def fap_rows(
    semantics: FapSemantics,
    feature_points: Sequence[FeaturePoint],
    fapu: Mapping[Fapu, float],
    links: Mapping[FeaturePoint, Link] | None = None,
    masks: NDArray[np.bool_] | None = None,
) -> Array:
    """(3K, 68) float64: FAP values (FAP units) -> displacements of ``feature_points`` (row
    ``3 k + axis``), in the units of ``fapu`` (FAPU0 / 1024 per unit; mesh units on a face).

    ``masks`` (K, 3) bool: a point moves only along its masked axes (a face's control axes,
    docs/ALGORITHM.md §4), before and after the links are added.

    Points the semantics lists take its rows; the others the standard rows. Then each link
    ``follower -> (leader, factor)`` adds ``factor[a] × row(leader, a)`` to the follower's row
    (the leader's own rows, one level), unless the semantics has complete rows and lists the
    follower. Links whose points are not both in ``feature_points`` are skipped (the caller
    checks them). FAPs whose unit ``fapu`` lacks have zero columns.
    """
    standard = semantics if semantics.is_standard else standard_semantics()
    units = fap_units(fapu)
    usable = np.isfinite(units)
    scale = np.where(usable, units, 0.0)
    k = len(feature_points)
    own = np.zeros((k, 3, NUM_FAPS))
    listed = np.zeros(k, dtype=np.bool_)
    for i, point in enumerate(feature_points):
        row = semantics.row_of(point)
        if row is not None:
            listed[i] = True
        else:
            row = standard.row_of(point)
        if row is not None:
            own[i] = row * scale
    keep = None if masks is None else np.asarray(masks, dtype=np.float64)[:, :, None]
    if keep is not None:
        own *= keep
    out = own.copy()
    pos = {p: i for i, p in enumerate(feature_points)}
    for follower, (leader, factor) in (links or {}).items():
        if follower not in pos or leader not in pos:
            continue
        if semantics.complete_rows and listed[pos[follower]]:
            continue
        out[pos[follower]] += np.asarray(factor, dtype=np.float64)[:, None] * own[pos[leader]]
    if keep is not None:
        out *= keep
    return out.reshape(3 * k, NUM_FAPS)


# -- the file format -------------------------------------------------------------------------


def semantics_to_json(semantics: FapSemantics) -> dict[str, Any]:
    """The ``facecast-semantics/1`` object of a semantics (coefficients rounded to 1e-6)."""
    points: dict[str, dict[str, list[float]]] = {}
    for point, row in zip(semantics.points, semantics.coefficients, strict=True):
        entries = {
            str(n): [round(float(c), 6) + 0.0 for c in row[:, n - 1]]
            for n in TRANSLATION_FAPS
            if np.any(np.round(row[:, n - 1], 6) != 0.0)
        }
        if entries:
            points[point.label] = entries
    return {
        "format": FORMAT,
        "name": semantics.name,
        "complete_rows": semantics.complete_rows,
        "provenance": dict(semantics.provenance),
        "points": points,
    }


def _vector(value: object, where: str) -> tuple[float, float, float]:
    if not isinstance(value, list) or len(value) != 3:
        raise SemanticsError(f"{where}: expected [x, y, z]")
    out = []
    for c in value:
        if isinstance(c, bool) or not isinstance(c, int | float) or not math.isfinite(c):
            raise SemanticsError(f"{where}: {c!r} is not a finite number")
        if abs(c) > MAX_COEFFICIENT:
            raise SemanticsError(f"{where}: |{c}| > {MAX_COEFFICIENT} FAPU per FAPU")
        out.append(float(c))
    return (out[0], out[1], out[2])


def _fap_number(key: str, where: str) -> int:
    try:
        number = int(key)
    except ValueError:
        raise SemanticsError(f"{where}: {key!r} is not a FAP number") from None
    if number not in TRANSLATION_FAPS:
        raise SemanticsError(
            f"{where}: FAP {number} is not a translation of a feature point (a semantics "
            "gives coefficients for FAPs 3-22, 27-28, 31-46 and 51-68 only)"
        )
    return number


def semantics_from_json(obj: object, source: str = "<semantics>") -> FapSemantics:
    """Parse a ``facecast-semantics/1`` object; :class:`SemanticsError` says what is wrong."""
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        raise SemanticsError(f"{source}: not a {FORMAT} file (its 'format' must say so)")
    raw = obj.get("points")
    if not isinstance(raw, dict):
        raise SemanticsError(f"{source}: 'points' must map feature points to FAP vectors")
    complete = obj.get("complete_rows", True)
    provenance = obj.get("provenance", {})
    if not isinstance(complete, bool) or not isinstance(provenance, dict):
        raise SemanticsError(f"{source}: 'complete_rows' is true/false, 'provenance' an object")
    points: list[FeaturePoint] = []
    rows: list[Array] = []
    for label, entries in raw.items():
        try:
            point = FeaturePoint.parse(str(label))
        except ProtocolError as exc:
            raise SemanticsError(f"{source}: points[{label!r}]: {exc}") from None
        if not isinstance(entries, dict):
            raise SemanticsError(f"{source}: points[{label!r}] must map FAP numbers to [x, y, z]")
        row = np.zeros((3, NUM_FAPS))
        for key, value in entries.items():
            where = f"{source}: points[{label!r}][{key!r}]"
            row[:, _fap_number(str(key), where) - 1] = _vector(value, where)
        points.append(point)
        rows.append(row)
    coef = np.stack(rows) if rows else np.zeros((0, 3, NUM_FAPS))
    name = obj.get("name")
    if not isinstance(name, str):
        raise SemanticsError(f"{source}: 'name' must be a string")
    return FapSemantics(name, tuple(points), coef, complete, provenance)


def load_semantics(path: str | Path) -> FapSemantics:
    """Read a ``facecast-semantics/1`` JSON file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        reason = os_error_reason(exc)
        raise SemanticsError(f"{p}: cannot read the semantics file: {reason}") from None
    except UnicodeDecodeError:
        raise SemanticsError(f"{p}: not a UTF-8 JSON semantics file") from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SemanticsError(f"{p}:{exc.lineno}: not valid JSON: {exc.msg}") from None
    return semantics_from_json(obj, str(p))


@cache
def shipped_semantics() -> FapSemantics:
    """The calibrated semantics shipped with facecast (its provenance says how it was fitted)."""
    text = resources.files("protocol").joinpath(DEFAULT_FILE).read_text("utf-8")
    return semantics_from_json(json.loads(text), DEFAULT_FILE)


def resolve_semantics(spec: str | FapSemantics | None) -> FapSemantics:
    """``None`` or ``"calibrated"``: the shipped calibrated semantics; ``"standard"``: the
    standard one; anything else: a ``facecast-semantics/1`` file path."""
    if isinstance(spec, FapSemantics):
        return spec
    if spec is None or spec == CALIBRATED:
        return shipped_semantics()
    if spec == STANDARD:
        return standard_semantics()
    path = Path(spec)
    if not path.is_file():
        raise SemanticsError(
            f"semantics {spec!r}: not 'calibrated', 'standard' or an existing {FORMAT} file"
        )
    return load_semantics(path)
