"""Mask lines and value lines of a ``.fap`` file: which FAPs a frame carries, and their values.

How FAP 1 and FAP 2 entries are told apart
------------------------------------------
Greta (Java) writes a masked FAP 1 or 2 as ONE integer; everyone else writes 4 and 6 fields.
The mask says how many low-level FAPs (n) the line carries, so the number of values after the
frame number decides, with no guessing from the values themselves:

===============================  ================================================
FAP 1 only                       n + 4 → four fields; n + 1 → one integer
FAP 2 only                       n + 6 → six fields;  n + 1 → one integer
FAP 1 and FAP 2                  n + 10, n + 7 (FAP 1 single), n + 5 (FAP 2 single),
                                 n + 2 (both single)
===============================  ================================================

All of these counts are distinct, and so are the same counts plus one (the stray trailing value
VREng leaves on a last line), so every value line has at most one reading. A single integer is
read as ``select1`` with the other fields at their defaults (blend/intensity 63). A stray extra
value is accepted only on the last value line of the file.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Final, TypeVar

import numpy as np
from numpy.typing import NDArray

from protocol.errors import TableError
from protocol.fapfile.lines import Line
from protocol.fapfile.model import (
    DECIMAL_RE,
    EXPRESSION_FIELDS,
    INT_RE,
    VISEME_FIELDS,
    finite_float,
)
from protocol.fapfile.quirks import Quirk, QuirkLog
from protocol.faps import NUM_FAPS
from protocol.frame import Expression, FapFrame, Viseme
from protocol.limits import MAX_FRAME_NUMBER

MASK_TOKENS_GRETA_JAVA: Final = NUM_FAPS + 1
_FLOAT32_MAX: Final = float(np.finfo(np.float32).max)
_NONFINITE_RE: Final = re.compile(r"[+-]?(?:nan|inf|infinity)", re.IGNORECASE)
_HighLevel = TypeVar("_HighLevel", Viseme, Expression)


@dataclass(frozen=True, slots=True)
class Mask:
    """A parsed mask line: (68,) bool, True where the frame carries the FAP (index n - 1)."""

    mask: NDArray[np.bool_]
    bits: list[int]
    """The indices of the masked FAPs, ascending."""


@dataclass(frozen=True, slots=True)
class Layout:
    """How a value line spells its entries (from its token count, see the module doc)."""

    viseme_single: bool
    expression_single: bool
    extra: bool
    """One stray value at the end (accepted on the last line only)."""


def check_mask(line: Line, log: QuirkLog) -> None:
    """Raise unless ``line`` is 68 (or Greta Java's 69) tokens 0/1."""
    tokens = line.tokens
    if len(tokens) not in (NUM_FAPS, MASK_TOKENS_GRETA_JAVA):
        raise log.error(
            line.number,
            f"expected a mask line of {NUM_FAPS} tokens 0/1 (FAP 1..68), found "
            f"{len(tokens)} token(s)",
        )
    for position, token in enumerate(tokens, start=1):
        if token not in ("0", "1"):
            what = f"FAP {position}" if position <= NUM_FAPS else "the 69th token"
            raise log.error(line.number, f"mask token {token!r} for {what}: expected 0 or 1")
    if len(tokens) == MASK_TOKENS_GRETA_JAVA and tokens[-1] != "0":
        raise log.error(
            line.number,
            "the 69th mask token is 1, but there is no FAP 69: expected 68 mask tokens",
        )


def parse_mask(line: Line, log: QuirkLog) -> Mask:
    """The mask of a mask line (Greta Java's 69th token reported and ignored)."""
    check_mask(line, log)
    tokens = line.tokens
    if len(tokens) == MASK_TOKENS_GRETA_JAVA:
        log.quirk(
            line.number,
            Quirk.MASK_69,
            "69 mask tokens (Greta Java); the 69th, always 0, ignored",
        )
    bits = [i for i in range(NUM_FAPS) if tokens[i] == "1"]
    mask = np.zeros(NUM_FAPS, dtype=np.bool_)
    mask[bits] = True
    return Mask(mask, bits)


def parse_values(
    line: Line, mask: Mask, index: int, fps: float, *, is_last: bool, divisor: float, log: QuirkLog
) -> FapFrame:
    """Frame ``index`` (0-based, stamped ``index / fps`` s) from its value line.

    Low-level values are divided by ``divisor`` (a 2.0 file read as VREng does).
    """
    tokens = line.tokens
    number = _frame_number(line, index, log)
    has_viseme, has_expression = bool(mask.mask[0]), bool(mask.mask[1])
    low = [i for i in mask.bits if i >= 2]
    layout = entry_layout(
        line, len(tokens) - 1, len(low), has_viseme, has_expression, is_last=is_last, log=log
    )
    position = 1
    viseme: Viseme | None = None
    expression: Expression | None = None
    if has_viseme:
        width = 1 if layout.viseme_single else VISEME_FIELDS
        viseme = _high_level(line, tokens[position : position + width], Viseme, 1, log)
        position += width
    if has_expression:
        width = 1 if layout.expression_single else EXPRESSION_FIELDS
        expression = _high_level(line, tokens[position : position + width], Expression, 2, log)
        position += width
    values = np.zeros(NUM_FAPS, dtype=np.float32)
    for i, token in zip(low, tokens[position : position + len(low)], strict=True):
        values[i] = parse_value(line.number, token, i + 1, log) / divisor
    if layout.extra:
        # The stray token is ignored, but only if it could be a value at all.
        parse_value(line.number, tokens[-1], NUM_FAPS + 1, log, what="the stray last value")
        log.quirk(
            line.number,
            Quirk.EXTRA_VALUE,
            f"one value more than the mask asks for on the last line ({tokens[-1]!r}); ignored",
        )
    return FapFrame(values, mask.mask, viseme, expression, number, index / fps)


def _frame_number(line: Line, index: int, log: QuirkLog) -> int:
    """The frame number a value line starts with; out-of-order numbers are quirks."""
    number = parse_int(line.number, line.tokens[0], "the frame number", log)
    if not 0 <= number <= MAX_FRAME_NUMBER:
        log.quirk(
            line.number,
            Quirk.FRAME_NUMBERING,
            f"frame number {number} is outside 0..2^53-1 (what the wire and JavaScript "
            f"carry); numbered {index}, its position in the file",
        )
        return index
    if number != index:
        log.quirk(
            line.number,
            Quirk.FRAME_NUMBERING,
            f"frame number {number} where {index} was expected (frames count 0, 1, 2, ...; "
            "Xface uses the number as an array index); frames are kept in file order",
        )
    return number


def _high_level(
    line: Line, tokens: list[str], cls: type[_HighLevel], fap: int, log: QuirkLog
) -> _HighLevel:
    """FAP 1 (viseme) or FAP 2 (expression) from its fields."""
    what = "viseme" if fap == 1 else "expression"
    fields = [parse_int(line.number, t, f"a FAP {fap} ({what}) field", log) for t in tokens]
    try:
        return cls(*fields)
    except TableError as exc:
        raise log.error(line.number, f"FAP {fap} ({what}): {exc}") from None


def entry_layout(
    line: Line,
    count: int,
    low: int,
    has_viseme: bool,
    has_expression: bool,
    *,
    is_last: bool,
    log: QuirkLog,
) -> Layout:
    """The one layout whose entry count is ``count`` (see the module doc), else an error."""
    for layout in _layouts(has_viseme, has_expression):
        if _size(layout, low, has_viseme, has_expression) != count:
            continue
        if layout.extra and not is_last:
            raise log.error(
                line.number,
                f"one value more than the mask above asks for ({count} instead of "
                f"{count - 1}); a stray extra value is accepted only on the last line",
            )
        for single, fap, fields in (
            (layout.viseme_single, 1, VISEME_FIELDS),
            (layout.expression_single, 2, EXPRESSION_FIELDS),
        ):
            if single:
                log.quirk(
                    line.number,
                    Quirk.FAP12_SINGLE,
                    f"FAP {fap} written as one integer (Greta Java) instead of {fields} "
                    "fields; read as its select1 with the other fields at their defaults",
                )
        return layout
    expected = _size(Layout(False, False, False), low, has_viseme, has_expression)
    parts = [f"{low} masked low-level FAP value(s)"]
    if has_viseme:
        parts.append(f"{VISEME_FIELDS} FAP 1 (viseme) fields")
    if has_expression:
        parts.append(f"{EXPRESSION_FIELDS} FAP 2 (expression) fields")
    raise log.error(
        line.number,
        f"expected a value line: the frame number, then {expected} value(s) "
        f"({' + '.join(parts)}) as the mask above it says; found {count}",
    )


def _layouts(has_viseme: bool, has_expression: bool) -> list[Layout]:
    """Every layout a line of this mask may have, the standard one first."""
    return [
        Layout(v_single, e_single, extra)
        for extra in (False, True)
        for v_single in ((False, True) if has_viseme else (False,))
        for e_single in ((False, True) if has_expression else (False,))
    ]


def _size(layout: Layout, low: int, has_viseme: bool, has_expression: bool) -> int:
    """The entries after the frame number that ``layout`` takes."""
    total = low + int(layout.extra)
    if has_viseme:
        total += 1 if layout.viseme_single else VISEME_FIELDS
    if has_expression:
        total += 1 if layout.expression_single else EXPRESSION_FIELDS
    return total


def parse_int(line: int, token: str, what: str, log: QuirkLog) -> int:
    """An integer token (an integral decimal is a quirk)."""
    if INT_RE.fullmatch(token):
        if len(token) > 18:
            raise log.error(line, f"{what} is {token!r}: too large (at most 18 digits)")
        return int(token)
    value = finite_float(token)
    if value is not None and value.is_integer() and abs(value) < 1e18:
        log.quirk(line, Quirk.DECIMAL_VALUE, f"decimal {token!r} for {what}; read as an integer")
        return int(value)
    raise log.error(line, f"{what} is {token!r}: expected an integer")


def parse_value(line: int, token: str, fap: int, log: QuirkLog, what: str | None = None) -> float:
    """The value of FAP ``fap`` (a decimal is a quirk, kept as written)."""
    label = what or f"FAP {fap}"
    decimal = False
    if INT_RE.fullmatch(token):
        value = float(int(token)) if len(token) < 60 else math.inf
    elif DECIMAL_RE.fullmatch(token):
        value = float(token)
        decimal = True
    elif _NONFINITE_RE.fullmatch(token):
        raise log.error(line, f"{label} is {token!r}: expected a finite number")
    else:
        raise log.error(line, f"{label} is {token!r}: expected an integer")
    if not abs(value) <= _FLOAT32_MAX:
        raise log.error(line, f"{label} is {token!r}: too large for a FAP value (float32)")
    if decimal:
        log.quirk(
            line,
            Quirk.DECIMAL_VALUE,
            f"decimal value {token!r} for {label}; FAP values are integers in FAPU "
            "(kept as written; the writer rounds)",
        )
    return value
