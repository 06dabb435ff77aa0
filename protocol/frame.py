"""One frame of MPEG-4 FAPs: the unit that flows from a source to the deformer.

``values`` is a (68,) float32 vector indexed by :func:`protocol.faps.fap_index` (FAP n at
``n - 1``), in FAP units (value × FAPU is the displacement). ``mask`` says which FAPs the frame
carries; unmasked entries are 0. FAP 1 and 2 are carried as :class:`Viseme` / :class:`Expression`
field sets, never in ``values``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from protocol.errors import TableError
from protocol.faps import BLEND_MAX, EXPRESSIONS, NUM_FAPS, VISEMES, fap_index

_set = object.__setattr__  # how the frozen dataclasses' own __init__ assigns their fields
_VISEME_TOP = len(VISEMES) - 1
_EXPRESSION_TOP = len(EXPRESSIONS) - 1


def viseme_fields_valid(select1: object, select2: object, blend: object, define: object) -> bool:
    """True for plain ints in range (FAP 1's four fields); anything else needs the full check."""
    return (
        type(select1) is int
        and type(select2) is int
        and type(blend) is int
        and type(define) is int
        and 0 <= select1 <= _VISEME_TOP
        and 0 <= select2 <= _VISEME_TOP
        and 0 <= blend <= BLEND_MAX
        and 0 <= define <= 1
    )


def expression_fields_valid(
    select1: object,
    intensity1: object,
    select2: object,
    intensity2: object,
    init_face: object,
    define: object,
) -> bool:
    """True for plain ints in range (FAP 2's six fields); anything else needs the full check."""
    return (
        type(select1) is int
        and type(intensity1) is int
        and type(select2) is int
        and type(intensity2) is int
        and type(init_face) is int
        and type(define) is int
        and 0 <= select1 <= _EXPRESSION_TOP
        and 0 <= intensity1 <= BLEND_MAX
        and 0 <= select2 <= _EXPRESSION_TOP
        and 0 <= intensity2 <= BLEND_MAX
        and 0 <= init_face <= 1
        and 0 <= define <= 1
    )


@dataclass(frozen=True, slots=True)
class Viseme:
    """FAP 1: ``select1·(blend/63) + select2·(1 − blend/63)``; ids 0..14, blend 0..63."""

    select1: int
    select2: int = 0
    blend: int = BLEND_MAX
    define: int = 0

    def __post_init__(self) -> None:
        s1, s2, blend, define = self.select1, self.select2, self.blend, self.define
        # built for every frame read or decoded: the plain-int case is tested inline, and the
        # loop below only runs to word the error
        if viseme_fields_valid(s1, s2, blend, define):
            return
        for name, value, top in (
            ("viseme_select1", self.select1, len(VISEMES) - 1),
            ("viseme_select2", self.select2, len(VISEMES) - 1),
            ("viseme_blend", self.blend, BLEND_MAX),
            ("viseme_def", self.define, 1),
        ):
            _check_int(name, value, 0, top)

    @classmethod
    def from_checked(cls, select1: int, select2: int, blend: int, define: int) -> Viseme:
        """A viseme from plain ints already known to be in range (skips ``__post_init__``)."""
        viseme = object.__new__(cls)
        _set(viseme, "select1", select1)
        _set(viseme, "select2", select2)
        _set(viseme, "blend", blend)
        _set(viseme, "define", define)
        return viseme

    def fields(self) -> tuple[int, int, int, int]:
        """The four integers a ``.fap`` file writes for FAP 1."""
        return (self.select1, self.select2, self.blend, self.define)


@dataclass(frozen=True, slots=True)
class Expression:
    """FAP 2: ``expr1·(intensity1/63) + expr2·(intensity2/63)``; ids 0..6, intensities 0..63."""

    select1: int
    intensity1: int = BLEND_MAX
    select2: int = 0
    intensity2: int = 0
    init_face: int = 0
    define: int = 0

    def __post_init__(self) -> None:
        e1, i1, e2, i2 = self.select1, self.intensity1, self.select2, self.intensity2
        init, define = self.init_face, self.define
        if expression_fields_valid(e1, i1, e2, i2, init, define):
            return
        top = len(EXPRESSIONS) - 1
        for name, value, hi in (
            ("expression_select1", self.select1, top),
            ("expression_intensity1", self.intensity1, BLEND_MAX),
            ("expression_select2", self.select2, top),
            ("expression_intensity2", self.intensity2, BLEND_MAX),
            ("init_face", self.init_face, 1),
            ("expression_def", self.define, 1),
        ):
            _check_int(name, value, 0, hi)

    @classmethod
    def from_checked(
        cls,
        select1: int,
        intensity1: int,
        select2: int,
        intensity2: int,
        init_face: int,
        define: int,
    ) -> Expression:
        """An expression from plain ints already known to be in range (skips ``__post_init__``)."""
        expression = object.__new__(cls)
        _set(expression, "select1", select1)
        _set(expression, "intensity1", intensity1)
        _set(expression, "select2", select2)
        _set(expression, "intensity2", intensity2)
        _set(expression, "init_face", init_face)
        _set(expression, "define", define)
        return expression

    def fields(self) -> tuple[int, int, int, int, int, int]:
        """The six integers a ``.fap`` file writes for FAP 2."""
        return (
            self.select1,
            self.intensity1,
            self.select2,
            self.intensity2,
            self.init_face,
            self.define,
        )


def _check_int(name: str, value: int, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise TableError(f"{name} = {value!r} is out of range {lo}..{hi}")


def _zeros() -> NDArray[np.float32]:
    return np.zeros(NUM_FAPS, dtype=np.float32)


def _no_mask() -> NDArray[np.bool_]:
    return np.zeros(NUM_FAPS, dtype=np.bool_)


@dataclass(slots=True)
class FapFrame:
    """One FAP frame.

    Attributes:
        values: (68,) float32, FAP units; index ``n - 1`` holds FAP n; 0 where unmasked;
            entries 0 and 1 (FAP 1, 2) are always 0.
        mask: (68,) bool; True where the frame carries the FAP (FAP 1/2: iff the field set is set).
        viseme: FAP 1 fields, or None.
        expression: FAP 2 fields, or None.
        number: frame number as the source counts it.
        timestamp: capture time in seconds (source clock), or None.
    """

    values: NDArray[np.float32] = field(default_factory=_zeros)
    mask: NDArray[np.bool_] = field(default_factory=_no_mask)
    viseme: Viseme | None = None
    expression: Expression | None = None
    number: int = 0
    timestamp: float | None = None

    def __post_init__(self) -> None:
        self.values = np.ascontiguousarray(self.values, dtype=np.float32)
        self.mask = np.ascontiguousarray(self.mask, dtype=np.bool_)
        if self.values.shape != (NUM_FAPS,) or self.mask.shape != (NUM_FAPS,):
            raise TableError(
                f"a FAP frame needs 68 values and a 68-entry mask, got {self.values.shape} "
                f"and {self.mask.shape}"
            )
        # a finite sum of squares means finite values (one BLAS call; in float64, where float32
        # squares cannot overflow); else test each
        wide = self.values.astype(np.float64)
        if not math.isfinite(np.dot(wide, wide)) and not np.all(np.isfinite(self.values)):
            bad = [int(i) + 1 for i in np.flatnonzero(~np.isfinite(self.values))]
            raise TableError(f"FAP values must be finite numbers; FAPs {bad} are not")
        self.mask[0] = self.viseme is not None
        self.mask[1] = self.expression is not None
        # "0 where unmasked" is what the wire and .fap files carry: a stray value here would
        # deform the server's face but vanish from every recording and compact viewer.
        stray = ~self.mask
        stray[:2] = True
        if self.values[stray].any():
            self.values = np.where(stray, np.float32(0.0), self.values).astype(np.float32)

    @classmethod
    def from_checked(
        cls,
        values: NDArray[np.float32],
        mask: NDArray[np.bool_],
        viseme: Viseme | None,
        expression: Expression | None,
        number: int,
        timestamp: float | None,
    ) -> FapFrame:
        """A frame from parts that already satisfy every invariant ``__post_init__`` enforces.

        For decoders that validated the fields themselves (``protocol.messages``): ``values``
        and ``mask`` are fresh C-contiguous (68,) float32 / bool arrays the frame may own,
        ``values`` is finite with entries 0 and 1 at 0, and ``mask[0]`` / ``mask[1]`` say
        whether ``viseme`` / ``expression`` are set. Nothing is checked or copied.
        """
        frame = object.__new__(cls)
        frame.values = values
        frame.mask = mask
        frame.viseme = viseme
        frame.expression = expression
        frame.number = number
        frame.timestamp = timestamp
        return frame

    @classmethod
    def from_mapping(
        cls,
        faps: Mapping[int, float],
        *,
        viseme: Viseme | None = None,
        expression: Expression | None = None,
        number: int = 0,
        timestamp: float | None = None,
    ) -> FapFrame:
        """Build a frame from ``{fap_number: value}`` for low-level FAPs (3..68)."""
        values = _zeros()
        mask = _no_mask()
        for number_, value in faps.items():
            i = fap_index(number_)
            if i < 2:
                raise TableError(
                    f"FAP {number_} is high-level: pass it as viseme=/expression=, not a value"
                )
            values[i] = value
            mask[i] = True
        return cls(values, mask, viseme, expression, number, timestamp)

    def as_mapping(self) -> dict[int, float]:
        """``{fap_number: value}`` for the masked low-level FAPs."""
        return {int(i) + 1: float(self.values[i]) for i in np.flatnonzero(self.mask) if i >= 2}

    def __iter__(self) -> Iterator[tuple[int, float]]:
        return iter(self.as_mapping().items())

    def get(self, number: int) -> float:
        """The value of low-level FAP ``number`` (0 when unmasked)."""
        return float(self.values[fap_index(number)])

    def copy(self) -> FapFrame:
        return FapFrame(
            self.values.copy(),
            self.mask.copy(),
            self.viseme,
            self.expression,
            self.number,
            self.timestamp,
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, FapFrame):
            return NotImplemented
        return (
            bool(np.array_equal(self.values, other.values))
            and bool(np.array_equal(self.mask, other.mask))
            and self.viseme == other.viseme
            and self.expression == other.expression
            and self.number == other.number
            and self.timestamp == other.timestamp
        )

    __hash__ = None  # type: ignore[assignment]
