"""ASCII ``.fap`` files: a lazy, quirk-tolerant reader and a writer of the standard form.

The format (mpeg4.md §6), as Xface, old Greta (C++), Greta (Java) and VREng write it::

    <version> <name> <fps> <nframes>      header
    <m1> ... <m68>                        mask line: 68 tokens 0/1, FAP 1..68
    <frame> <values of the masked FAPs>   value line
    ...                                   a mask line and a value line per frame

Values are integers in FAPU (AU for rotations). A masked FAP 1 (viseme) takes four fields
``select1 select2 blend define``; a masked FAP 2 (expression) takes six fields
``select1 intensity1 select2 intensity2 init_face define``.

Reading
-------
:class:`FapReader` iterates :class:`~protocol.frame.FapFrame` objects from any iterable of
lines (an open text file, ``io.StringIO``, a list); it never holds more than one frame. It
accepts every file in ``shared/realdata/fap`` and every quirk of mpeg4.md §6. Each repaired
quirk is reported once per file as a :class:`FapWarning` (``code`` is a :class:`Quirk`; later
occurrences are counted in :attr:`FapReader.counts`); in strict mode the first quirk raises
:class:`~protocol.errors.FapFileError` instead. What cannot be read raises ``FapFileError``
naming ``source:line`` and what was expected. Strict mode therefore accepts exactly the
standard form that :func:`write_fap` produces.

Pass lines with their terminators (``open(path, encoding="utf-8", newline="")`` keeps CRLF
visible; text-mode files opened the default way translate it silently, which only hides the
``crlf`` quirk).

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

import contextlib
import io
import logging
import math
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TextIO

import numpy as np
from numpy.typing import NDArray

from .errors import FapFileError, TableError
from .faps import NUM_FAPS
from .frame import Expression, FapFrame, Viseme
from .messages import MAX_FRAME_NUMBER

__all__ = [
    "DEFAULT_FPS",
    "STANDARD_VERSION",
    "VRENG_V20_DIVISOR",
    "WRITER_FPS_ROUNDED",
    "FapFile",
    "FapHeader",
    "FapReader",
    "FapWarning",
    "FapWriter",
    "Quirk",
    "format_frame",
    "format_header",
    "header_fps",
    "read_fap",
    "sanitize_name",
    "write_fap",
]

STANDARD_VERSION = "2.1"
"""The version the writer puts in the header (what Xface, old Greta and Greta Java write)."""

DEFAULT_FPS = 25.0
"""Frame rate assumed when a file has no usable header: every real 2.1 file uses 25 fps."""

VRENG_V20_DIVISOR = 20.0
"""VREng divides version-2.0 FAP values by this (``FAPV20_DIV``); no other tool does."""

WRITER_FPS_ROUNDED = "fps_rounded"
"""``code`` of the writer's note when it rounded the frame rate to an integer."""

HEADER_FPS_RANGE = (1e-3, 1e6)
"""Frame rates a header may give: beyond them ``index / fps`` timestamps overflow or collapse."""

VISEME_FIELDS = 4
EXPRESSION_FIELDS = 6
_MASK_TOKENS_GRETA_JAVA = NUM_FAPS + 1
_FLOAT32_MAX = float(np.finfo(np.float32).max)
_COUNT_WIDTH = 10

_INT_RE = re.compile(r"[+-]?[0-9]+")
_DECIMAL_RE = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_NONFINITE_RE = re.compile(r"[+-]?(?:nan|inf|infinity)", re.IGNORECASE)
# GC's reader skips any *token* that starts with '#', to the end of the line.
_COMMENT_RE = re.compile(r"(?:^|\s)#")
_NAME_UNSAFE_RE = re.compile(r"[\s#]+")

# Where the writer reports a rounded frame rate when its caller collects no notes.
_log = logging.getLogger(__name__)


class Quirk(StrEnum):
    """Deviations from the standard form that the reader repairs (the ``code`` of a warning).

    Each names a habit of a real tool (mpeg4.md §6); the comment says which reader it breaks.
    """

    COMMENT = "comment"  # '#' comments: Xface reads one only at the very start, Greta Java none
    CRLF = "crlf"  # CRLF or CR line endings (old Greta, SEMAINE, Xface's bundled copies)
    TAB = "tab"  # TAB separators (VREng jag.fap value lines)
    TRAILING_SPACE = "trailing_space"  # whitespace at the end of a line (Xface, Greta, VREng)
    BLANK_LINE = "blank_line"  # empty line; Greta Java reads lines strictly in pairs
    NO_FINAL_NEWLINE = "no_final_newline"  # last line unterminated (VREng, SEMAINE)
    HEADER_NAME_SPACES = "header_name_spaces"  # name with spaces: Xface and old Greta misparse
    NO_HEADER = "no_header"  # the first line is already a mask line
    SHORT_HEADER = "short_header"  # fewer than 4 header tokens (SEMAINE's lone "960")
    VERSION_2_0 = "version_2_0"  # VREng reads 2.0 values as 20× FAPU; nobody else does
    UNKNOWN_VERSION = "unknown_version"  # neither 2.0 nor 2.1
    MASK_69 = "mask_69"  # Greta Java's 69th mask token; Xface then takes it as the frame number
    FAP12_SINGLE = "fap12_single"  # FAP 1/2 as one integer (Greta Java); Xface and GC misread
    EXTRA_VALUE = "extra_value"  # one value too many on the last line (VREng, SEMAINE)
    DECIMAL_VALUE = "decimal_value"  # a non-integer token (Xface writes floats); GC/GJ fail
    FRAME_NUMBERING = "frame_numbering"  # frames not numbered 0..n-1; Xface indexes by number
    FRAME_COUNT = "frame_count"  # header frame count differs from the frames in the file


@dataclass(frozen=True, slots=True)
class FapWarning:
    """A quirk the reader repaired: where (``source:line``), which (``code``), and what it did."""

    source: str
    line: int | None
    code: str
    message: str

    @property
    def where(self) -> str:
        return f"{self.source}:{self.line}" if self.line is not None else self.source

    def __str__(self) -> str:
        return f"{self.where}: {self.message} [{self.code}]"


@dataclass(frozen=True, slots=True)
class FapHeader:
    """The header as the file declares it.

    Attributes:
        version: the first header token as written (``"2.1"``, ``"2.0"``); ``""`` when the
            file has no usable header.
        name: the tokens between the version and the frame rate, joined by one space (may
            contain spaces or a Windows path); ``""`` when absent.
        fps: frames per second (> 0); :data:`DEFAULT_FPS` when the file has no header.
        declared_frames: the frame count the header claims, or None when it has none.
        line: the header's line number (1-based), or None when the file has no header.
    """

    version: str
    name: str
    fps: float
    declared_frames: int | None
    line: int | None = None


@dataclass(slots=True)
class FapFile:
    """A whole ``.fap`` file in memory (see :func:`read_fap`)."""

    header: FapHeader
    frames: list[FapFrame]
    warnings: list[FapWarning] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def fps(self) -> float:
        return self.header.fps

    @property
    def duration(self) -> float:
        """Seconds: frame count / fps."""
        return len(self.frames) / self.header.fps


@dataclass(frozen=True, slots=True)
class _Line:
    number: int
    tokens: list[str]


def _strip_terminator(raw: str) -> tuple[str, str]:
    if raw.endswith("\r\n"):
        return raw[:-2], "\r\n"
    if raw.endswith(("\n", "\r")):
        return raw[:-1], raw[-1]
    return raw, ""


class FapReader:
    """Lazily read FAP frames from lines of a ``.fap`` file.

    ``FapReader(lines, source="name", strict=False)`` is an iterator of
    :class:`~protocol.frame.FapFrame` (values (68,) float32 in FAPU/AU, ``number`` = the frame
    number written in the file, ``timestamp`` = index / fps seconds, index counting frames
    from 0). It pulls one line at a time from ``lines`` (plus one line of look-ahead), so a
    file of any length is read in constant memory.

    Args:
        lines: the file's lines, preferably with their terminators.
        source: the name used in warnings and errors (usually the path).
        strict: raise :class:`FapFileError` on the first quirk instead of warning.
        vreng_v20: read version-2.0 files the way VREng does, dividing every low-level value
            by :data:`VRENG_V20_DIVISOR`. Off by default: only VREng gives 2.0 this meaning
            (mpeg4.md §6), and its own 2.0 files are plausible as plain FAPU.
        default_fps: frame rate to assume when the file has no usable header.

    Attributes:
        warnings: one :class:`FapWarning` per quirk code met so far (the first occurrence).
        counts: how many times each quirk code occurred so far.
    """

    def __init__(
        self,
        lines: Iterable[str],
        source: str = "<fap>",
        strict: bool = False,
        *,
        vreng_v20: bool = False,
        default_fps: float = DEFAULT_FPS,
    ) -> None:
        if not (math.isfinite(default_fps) and default_fps > 0):
            raise FapFileError(f"default_fps must be a positive number, got {default_fps!r}")
        self.source = source
        self.strict = strict
        self.vreng_v20 = vreng_v20
        self.default_fps = float(default_fps)
        self.warnings: list[FapWarning] = []
        self.counts: dict[str, int] = {}
        self._raw = iter(lines)
        self._significant = self._significant_lines()
        self._pending: _Line | None = None
        self._exhausted = False
        self._header: FapHeader | None = None
        self._divisor = 1.0
        self._frames = self._read_frames()
        self.frames_read = 0

    @classmethod
    def from_stream(
        cls,
        stream: TextIO,
        source: str | None = None,
        strict: bool = False,
        *,
        vreng_v20: bool = False,
    ) -> FapReader:
        """Read from an open text stream; ``source`` defaults to the stream's ``name``."""
        name = source if source is not None else str(getattr(stream, "name", "<stream>"))
        return cls(stream, name, strict, vreng_v20=vreng_v20)

    # -- public -----------------------------------------------------------------------------

    @property
    def header(self) -> FapHeader:
        """The header; reading it consumes only the lines up to the header."""
        if self._header is None:
            self._header = self._read_header()
        return self._header

    def __iter__(self) -> Iterator[FapFrame]:
        return self

    def __next__(self) -> FapFrame:
        return next(self._frames)

    # -- diagnostics ------------------------------------------------------------------------

    def _error(self, line: int | None, message: str) -> FapFileError:
        return FapFileError(message, source=self.source, line=line)

    def _quirk(self, line: int | None, code: Quirk, message: str) -> None:
        seen = self.counts.get(code, 0)
        self.counts[code] = seen + 1
        if self.strict:
            raise self._error(
                line,
                f"{message} [{code}]; strict mode accepts only the standard form "
                "(convert the file to repair it)",
            )
        if seen == 0:
            self.warnings.append(FapWarning(self.source, line, code, message))

    # -- lines ------------------------------------------------------------------------------

    def _significant_lines(self) -> Iterator[_Line]:
        """Lines that carry tokens, with comments and whitespace quirks reported."""
        number = 0
        terminated_any = False
        unterminated: int | None = None
        while True:
            try:
                raw = next(self._raw)
            except StopIteration:
                break
            except UnicodeDecodeError as exc:
                raise self._undecodable(number, exc) from exc
            if not isinstance(raw, str):
                raise self._error(number + 1, f"expected text lines, got {type(raw).__name__}")
            number += 1
            text, terminator = _strip_terminator(raw)
            if number == 1 and text.startswith("\ufeff"):
                text = text[1:]  # a UTF-8 byte-order mark (Windows editors) is not content
            unterminated = None if terminator else number
            if terminator:
                terminated_any = True
                if terminator != "\n":
                    self._quirk(number, Quirk.CRLF, "line ends in CRLF or CR; read as LF")
            match = _COMMENT_RE.search(text)
            if match is not None:
                code = text[: match.end() - 1]
                self._quirk(
                    number,
                    Quirk.COMMENT,
                    "'#' comment skipped (Xface and Greta Java cannot read comments)",
                )
            else:
                code = text
                if code and code != code.rstrip():
                    self._quirk(number, Quirk.TRAILING_SPACE, "trailing whitespace ignored")
            if "\t" in code:
                self._quirk(number, Quirk.TAB, "TAB separators read as spaces")
            tokens = code.split()
            if not tokens:
                if match is None:
                    self._quirk(number, Quirk.BLANK_LINE, "blank line skipped")
                continue
            yield _Line(number, tokens)
        # Only a file whose other lines carry terminators lacks a final newline; a caller
        # handing lines without any terminators (a list, splitlines()) gets no warning.
        if unterminated is not None and terminated_any:
            self._quirk(unterminated, Quirk.NO_FINAL_NEWLINE, "the last line has no newline")

    def _undecodable(self, lines_read: int, exc: UnicodeDecodeError) -> FapFileError:
        """The error for a stream whose decoder failed after ``lines_read`` complete lines.

        A text stream decodes a chunk at a time, so the bad byte lies on the next line or
        further into the failed chunk: the chunk's line breaks before it give its line.
        """
        line = lines_read + 1
        chunk = exc.object
        if isinstance(chunk, bytes | bytearray) and 0 <= exc.start <= len(chunk):
            before = bytes(chunk[: exc.start])
            line += before.count(b"\n") + before.replace(b"\r\n", b"").count(b"\r")
            bad = f"byte 0x{chunk[exc.start]:02x}" if exc.start < len(chunk) else "a byte"
        else:
            bad = "a byte"
        return self._error(
            line,
            f"the file is not {exc.encoding.upper()} text ({bad} cannot be decoded: "
            f"{exc.reason}); convert it to UTF-8, or read its bytes with read_fap, which "
            "replaces undecodable bytes",
        )

    def _next_line(self) -> _Line | None:
        if self._pending is not None:
            pending, self._pending = self._pending, None
            return pending
        if self._exhausted:
            return None
        line = next(self._significant, None)
        if line is None:
            self._exhausted = True
        return line

    def _peek_line(self) -> _Line | None:
        if self._pending is None:
            self._pending = self._next_line()
        return self._pending

    # -- header -----------------------------------------------------------------------------

    def _read_header(self) -> FapHeader:
        first = self._next_line()
        if first is None:
            raise self._error(
                None, "the file is empty: expected a header 'version name fps nframes'"
            )
        tokens = first.tokens
        if len(tokens) > 10 and all(_INT_RE.fullmatch(t) for t in tokens):
            # No header: the first line is already a mask (SEMAINE example2.fap at HEAD).
            self._check_mask(first)
            self._pending = first
            self._quirk(
                first.number,
                Quirk.NO_HEADER,
                f"no header line (the first line is a mask); assuming {self.default_fps:g} fps "
                "and an unknown frame count",
            )
            return FapHeader("", "", self.default_fps, None, None)
        if len(tokens) < 4:
            # Only numbers make a plausible truncated header (SEMAINE's lone "960"); anything
            # else is a file that is not FAP text at all (a few bytes of binary garbage).
            bad = next((t for t in tokens if _finite_float(t) is None), None)
            if bad is not None:
                raise self._error(
                    first.number,
                    f"header {' '.join(tokens)[:80]!r}: {bad[:40]!r} is not a number; expected "
                    "'version name fps nframes' (is this a .fap file?)",
                )
            self._quirk(
                first.number,
                Quirk.SHORT_HEADER,
                f"header {' '.join(tokens)!r} has {len(tokens)} token(s), expected "
                f"'version name fps nframes'; ignored, assuming {self.default_fps:g} fps and "
                "an unknown frame count",
            )
            return FapHeader("", "", self.default_fps, None, first.number)
        version, fps_token, count_token = tokens[0], tokens[-2], tokens[-1]
        name = " ".join(tokens[1:-2])
        if not _DECIMAL_RE.fullmatch(version):
            raise self._error(
                first.number,
                f"header starts with {version!r}: expected a version number such as 2.1 "
                "(header 'version name fps nframes')",
            )
        fps = _finite_float(fps_token)
        if fps is None or not HEADER_FPS_RANGE[0] <= fps <= HEADER_FPS_RANGE[1]:
            raise self._error(
                first.number,
                f"header frame rate {fps_token!r} (second-to-last token): expected "
                f"{HEADER_FPS_RANGE[0]:g} to {HEADER_FPS_RANGE[1]:g} frames per second",
            )
        if not re.fullmatch(r"[+]?[0-9]{1,18}", count_token):
            raise self._error(
                first.number,
                f"header frame count {count_token!r} (last token): expected a whole number",
            )
        if len(tokens) > 4:
            self._quirk(
                first.number,
                Quirk.HEADER_NAME_SPACES,
                f"header name {name!r} contains spaces; read the version from the first "
                "token and fps and frame count from the last two",
            )
        version_value = float(version)
        if version_value == 2.0:
            if self.vreng_v20:
                self._divisor = VRENG_V20_DIVISOR
                message = (
                    "version 2.0: values divided by 20 as VREng reads 2.0 files (vreng_v20 on)"
                )
            else:
                message = (
                    "version 2.0: values read as FAPU as written; only VREng reads 2.0 values "
                    "as 20x larger (reader option vreng_v20, --vreng-v20, divides them by 20)"
                )
            self._quirk(first.number, Quirk.VERSION_2_0, message)
        elif version_value != 2.1:
            self._quirk(
                first.number,
                Quirk.UNKNOWN_VERSION,
                f"unknown version {version!r}; read as {STANDARD_VERSION}",
            )
        return FapHeader(version, name, fps, int(count_token), first.number)

    # -- frames -----------------------------------------------------------------------------

    def _read_frames(self) -> Iterator[FapFrame]:
        header = self.header
        index = 0
        while True:
            mask_line = self._next_line()
            if mask_line is None:
                break
            mask, bits = self._parse_mask(mask_line)
            value_line = self._next_line()
            if value_line is None:
                raise self._error(
                    mask_line.number,
                    "the file ends after this mask line: expected a value line "
                    "(frame number, then the masked FAPs' values)",
                )
            is_last = self._peek_line() is None
            frame = self._parse_values(value_line, mask, bits, index, header.fps, is_last)
            index += 1
            self.frames_read = index
            yield frame
        if header.declared_frames is not None and header.declared_frames != index:
            self._quirk(
                header.line,
                Quirk.FRAME_COUNT,
                f"the header declares {header.declared_frames} frames but the file has {index}",
            )

    def _check_mask(self, line: _Line) -> None:
        tokens = line.tokens
        if len(tokens) not in (NUM_FAPS, _MASK_TOKENS_GRETA_JAVA):
            raise self._error(
                line.number,
                f"expected a mask line of {NUM_FAPS} tokens 0/1 (FAP 1..68), found "
                f"{len(tokens)} token(s)",
            )
        for position, token in enumerate(tokens, start=1):
            if token not in ("0", "1"):
                what = f"FAP {position}" if position <= NUM_FAPS else "the 69th token"
                raise self._error(line.number, f"mask token {token!r} for {what}: expected 0 or 1")
        if len(tokens) == _MASK_TOKENS_GRETA_JAVA and tokens[-1] != "0":
            raise self._error(
                line.number,
                "the 69th mask token is 1, but there is no FAP 69: expected 68 mask tokens",
            )

    def _parse_mask(self, line: _Line) -> tuple[NDArray[np.bool_], list[int]]:
        self._check_mask(line)
        tokens = line.tokens
        if len(tokens) == _MASK_TOKENS_GRETA_JAVA:
            self._quirk(
                line.number,
                Quirk.MASK_69,
                "69 mask tokens (Greta Java); the 69th, always 0, ignored",
            )
        bits = [i for i in range(NUM_FAPS) if tokens[i] == "1"]
        mask = np.zeros(NUM_FAPS, dtype=np.bool_)
        mask[bits] = True
        return mask, bits

    def _parse_values(
        self,
        line: _Line,
        mask: NDArray[np.bool_],
        bits: list[int],
        index: int,
        fps: float,
        is_last: bool,
    ) -> FapFrame:
        tokens = line.tokens
        number = self._parse_int(line.number, tokens[0], "the frame number")
        if not 0 <= number <= MAX_FRAME_NUMBER:
            self._quirk(
                line.number,
                Quirk.FRAME_NUMBERING,
                f"frame number {number} is outside 0..2^53-1 (what the wire and JavaScript "
                f"carry); numbered {index}, its position in the file",
            )
            number = index
        elif number != index:
            self._quirk(
                line.number,
                Quirk.FRAME_NUMBERING,
                f"frame number {number} where {index} was expected (frames count 0, 1, 2, ...; "
                "Xface uses the number as an array index); frames are kept in file order",
            )
        has_viseme = bool(mask[0])
        has_expression = bool(mask[1])
        low = [i for i in bits if i >= 2]
        viseme_single, expression_single, extra = self._entry_layout(
            line, len(tokens) - 1, len(low), has_viseme, has_expression, is_last
        )
        position = 1
        viseme: Viseme | None = None
        expression: Expression | None = None
        if has_viseme:
            width = 1 if viseme_single else VISEME_FIELDS
            fields = [
                self._parse_int(line.number, t, "a FAP 1 (viseme) field")
                for t in tokens[position : position + width]
            ]
            position += width
            try:
                viseme = Viseme(*fields)
            except TableError as exc:
                raise self._error(line.number, f"FAP 1 (viseme): {exc}") from None
        if has_expression:
            width = 1 if expression_single else EXPRESSION_FIELDS
            fields = [
                self._parse_int(line.number, t, "a FAP 2 (expression) field")
                for t in tokens[position : position + width]
            ]
            position += width
            try:
                expression = Expression(*fields)
            except TableError as exc:
                raise self._error(line.number, f"FAP 2 (expression): {exc}") from None
        values = np.zeros(NUM_FAPS, dtype=np.float32)
        for i, token in zip(low, tokens[position : position + len(low)], strict=True):
            values[i] = self._parse_value(line.number, token, i + 1) / self._divisor
        if extra:
            # The stray token is ignored, but only if it could be a value at all.
            self._parse_value(line.number, tokens[-1], NUM_FAPS + 1, what="the stray last value")
            self._quirk(
                line.number,
                Quirk.EXTRA_VALUE,
                f"one value more than the mask asks for on the last line ({tokens[-1]!r}); ignored",
            )
        return FapFrame(values, mask, viseme, expression, number, index / fps)

    def _entry_layout(
        self,
        line: _Line,
        count: int,
        low: int,
        has_viseme: bool,
        has_expression: bool,
        is_last: bool,
    ) -> tuple[bool, bool, bool]:
        """(viseme as one int, expression as one int, one stray value) from the token count."""
        layouts: list[tuple[bool, bool, bool]] = []
        for extra in (False, True):
            for v_single in (False, True) if has_viseme else (False,):
                for e_single in (False, True) if has_expression else (False,):
                    layouts.append((v_single, e_single, extra))

        def size(layout: tuple[bool, bool, bool]) -> int:
            v_single, e_single, extra = layout
            total = low + int(extra)
            if has_viseme:
                total += 1 if v_single else VISEME_FIELDS
            if has_expression:
                total += 1 if e_single else EXPRESSION_FIELDS
            return total

        for layout in layouts:
            if size(layout) != count:
                continue
            v_single, e_single, extra = layout
            if extra and not is_last:
                raise self._error(
                    line.number,
                    f"one value more than the mask above asks for ({count} instead of "
                    f"{count - 1}); a stray extra value is accepted only on the last line",
                )
            for single, fap, fields in (
                (v_single, 1, VISEME_FIELDS),
                (e_single, 2, EXPRESSION_FIELDS),
            ):
                if single:
                    self._quirk(
                        line.number,
                        Quirk.FAP12_SINGLE,
                        f"FAP {fap} written as one integer (Greta Java) instead of {fields} "
                        "fields; read as its select1 with the other fields at their defaults",
                    )
            return layout
        expected = size((False, False, False))
        parts = [f"{low} masked low-level FAP value(s)"]
        if has_viseme:
            parts.append(f"{VISEME_FIELDS} FAP 1 (viseme) fields")
        if has_expression:
            parts.append(f"{EXPRESSION_FIELDS} FAP 2 (expression) fields")
        raise self._error(
            line.number,
            f"expected a value line: the frame number, then {expected} value(s) "
            f"({' + '.join(parts)}) as the mask above it says; found {count}",
        )

    def _parse_int(self, line: int, token: str, what: str) -> int:
        if _INT_RE.fullmatch(token):
            if len(token) > 18:
                raise self._error(line, f"{what} is {token!r}: too large (at most 18 digits)")
            return int(token)
        value = _finite_float(token)
        if value is not None and value.is_integer() and abs(value) < 1e18:
            self._quirk(
                line, Quirk.DECIMAL_VALUE, f"decimal {token!r} for {what}; read as an integer"
            )
            return int(value)
        raise self._error(line, f"{what} is {token!r}: expected an integer")

    def _parse_value(self, line: int, token: str, fap: int, what: str | None = None) -> float:
        label = what or f"FAP {fap}"
        decimal = False
        if _INT_RE.fullmatch(token):
            value = float(int(token)) if len(token) < 60 else math.inf
        elif _DECIMAL_RE.fullmatch(token):
            value = float(token)
            decimal = True
        elif _NONFINITE_RE.fullmatch(token):
            raise self._error(line, f"{label} is {token!r}: expected a finite number")
        else:
            raise self._error(line, f"{label} is {token!r}: expected an integer")
        if not abs(value) <= _FLOAT32_MAX:
            raise self._error(line, f"{label} is {token!r}: too large for a FAP value (float32)")
        if decimal:
            self._quirk(
                line,
                Quirk.DECIMAL_VALUE,
                f"decimal value {token!r} for {label}; FAP values are integers in FAPU "
                "(kept as written; the writer rounds)",
            )
        return value


def _finite_float(token: str) -> float | None:
    if not _DECIMAL_RE.fullmatch(token):
        return None
    value = float(token)
    return value if math.isfinite(value) else None


def read_fap(
    data: str | bytes,
    source: str = "<fap>",
    strict: bool = False,
    *,
    vreng_v20: bool = False,
) -> FapFile:
    """Read a whole ``.fap`` file from its text (or UTF-8 bytes) into a :class:`FapFile`.

    Line terminators are kept (CRLF, LF, or a lone CR all end a line), so line numbers match
    what an editor shows. Raises :class:`FapFileError` when the file cannot be read.
    """
    text = data.decode("utf-8", errors="replace") if isinstance(data, bytes) else data
    reader = FapReader(io.StringIO(text, newline=""), source, strict, vreng_v20=vreng_v20)
    frames = list(reader)
    return FapFile(reader.header, frames, reader.warnings, reader.counts)


# -- writing --------------------------------------------------------------------------------


def sanitize_name(name: str) -> str:
    """A header name readers split correctly: whitespace and '#' become '_'; never empty."""
    cleaned = _NAME_UNSAFE_RE.sub("_", name.strip())
    return cleaned or "facecast"


def header_fps(fps: float) -> int:
    """The frame rate as the header carries it: ``fps`` rounded half up, at least 1.

    Old Greta reads the header with ``fscanf("%s %d %d")``: a fraction such as ``29.97`` stops
    the scan at the ``.``, leaving a frame count of 0, so the writer only writes integers.
    Raises :class:`FapFileError` unless ``fps`` is a positive finite number.
    """
    if not (math.isfinite(fps) and fps > 0):
        raise FapFileError(f"the frame rate must be a positive number, got {fps!r}")
    return max(1, math.floor(float(fps) + 0.5))


def _fps_note(fps: float, name: str) -> FapWarning | None:
    """The note for a frame rate the header cannot carry exactly, or None."""
    written = header_fps(fps)
    if float(fps) == written:
        return None
    return FapWarning(
        sanitize_name(name),
        1,
        WRITER_FPS_ROUNDED,
        f"frame rate {float(fps):.6g} written as {written} in the header (old Greta reads it "
        f"as an integer, and a fraction would leave it 0 frames); players run the file at "
        f"{written} fps",
    )


def _report(note: FapWarning | None, notes: list[FapWarning] | None) -> None:
    if note is None:
        return
    if notes is not None:
        notes.append(note)
    else:
        _log.warning("%s", note)


def format_header(name: str, fps: float, nframes: int, *, width: int = 0) -> str:
    """``"2.1 <name> <fps> <nframes>\\n"``; ``width`` zero-pads the count (for rewriting).

    ``fps`` is written as :func:`header_fps` rounds it, silently; :func:`write_fap` and
    :class:`FapWriter` report when that changes it.
    """
    if nframes < 0:
        raise FapFileError(f"the frame count must not be negative, got {nframes}")
    count = f"{nframes:0{width}d}"
    return f"{STANDARD_VERSION} {sanitize_name(name)} {header_fps(fps)} {count}\n"


def _round_half_away(value: float) -> int:
    return int(math.copysign(math.floor(abs(value) + 0.5), value))


def format_frame(frame: FapFrame, number: int) -> str:
    """The mask line and value line of one frame, each ending in ``\\n``.

    Low-level values are rounded half away from zero to integers; FAP 1 is written as its four
    viseme fields and FAP 2 as its six expression fields.
    """
    mask = frame.mask
    parts = [str(number)]
    if frame.viseme is not None:
        parts.extend(str(v) for v in frame.viseme.fields())
    if frame.expression is not None:
        parts.extend(str(v) for v in frame.expression.fields())
    values = frame.values
    parts.extend(str(_round_half_away(float(values[i]))) for i in np.flatnonzero(mask) if i >= 2)
    # bits 1-2 from the fields actually written (a viseme set after the frame was built)
    bits = [frame.viseme is not None, frame.expression is not None, *(bool(b) for b in mask[2:])]
    mask_line = " ".join("1" if bit else "0" for bit in bits)
    return f"{mask_line}\n{' '.join(parts)}\n"


def write_fap(
    frames: Iterable[FapFrame],
    fps: float,
    name: str = "facecast",
    *,
    notes: list[FapWarning] | None = None,
) -> str:
    """The standard form of ``frames`` as text.

    The output is what Xface (``FAPFile::open``) and old Greta (``ReadFapFile``) read
    correctly, because it keeps to what both parsers assume (mpeg4.md §6):

    * a 4-token header ``2.1 <name> <fps> <nframes>`` with no spaces in the name (both
      read the header token by token, so a name with spaces shifts fps and count);
    * an integer frame rate: old Greta reads the header with ``%s %d %d``, so ``29.97`` would
      end its scan at the ``.`` and leave it 0 frames. A fractional ``fps`` is rounded
      (:func:`header_fps`) and a :class:`FapWarning` with code :data:`WRITER_FPS_ROUNDED`
      says so: appended to ``notes`` when given, otherwise logged as a warning on this
      module's logger;
    * exactly 68 mask tokens per frame (Xface reads 68 and would take a 69th as the frame
      number);
    * FAP 1 as four integers and FAP 2 as six (both parsers read these field counts; a single
      integer desynchronises them);
    * integer values (old Greta reads ``%d``, Greta Java ``Integer.parseInt``);
    * frames numbered 0..n-1 in order (Xface indexes its frame array with the number);
    * LF line endings, no comments or trailing whitespace, and a final newline.

    Frame numbers in the input are not kept: the n-th frame is written as frame n - 1.
    """
    frame_list = list(frames)
    out = [format_header(name, fps, len(frame_list))]
    _report(_fps_note(fps, name), notes)
    out.extend(format_frame(frame, i) for i, frame in enumerate(frame_list))
    return "".join(out)


class FapWriter:
    """Append frames to a ``.fap`` text stream one at a time, flushing after each.

    The frames are in the same standard form as :func:`write_fap` (see there for why Xface and
    old Greta read it); only the header's count may be zero-padded.

    The header must carry the frame count, which a recorder does not know in advance. On a
    seekable stream the header is written first with a zero-padded count of fixed width
    (``0000000000``; C++ ``>>`` and ``%d``, ``atoi``, Java ``Integer.parseInt`` and this reader
    all read leading zeros as a decimal number), and :meth:`close` seeks back and overwrites it
    with the real count, same width, so nothing shifts. For a stream that cannot seek (pipe,
    socket), or whenever the count is known, pass ``nframes``: it is written unpadded and
    :meth:`close` raises :class:`FapFileError` if a different number of frames was written.

    Open files with ``newline="\\n"`` (so LF stays LF on every OS) and in ``"w"`` mode: in
    append mode writes ignore seeks, so the header could not be rewritten.

    A fractional ``fps`` is written rounded to an integer, with a note, as :func:`write_fap`
    does (``notes`` collects it; otherwise it is logged).

    The writer does not close the stream (the caller opened it).
    """

    def __init__(
        self,
        stream: TextIO,
        fps: float,
        name: str = "facecast",
        *,
        nframes: int | None = None,
        notes: list[FapWarning] | None = None,
    ) -> None:
        header_fps(fps)  # refuse a bad rate before anything reaches the stream
        self._stream = stream
        self._fps = fps
        self._name = name
        self._declared = nframes
        self._count = 0
        self._closed = False
        self._header_pos: int | None = None
        rewritable = _can_rewrite(stream)
        if nframes is None:
            if not rewritable:
                raise FapFileError(
                    "this stream cannot seek back to rewrite the header's frame count: "
                    "pass nframes= when writing to a pipe or socket",
                    source=str(getattr(stream, "name", "<stream>")),
                )
            self._header_pos = stream.tell()
            stream.write(format_header(name, fps, 0, width=_COUNT_WIDTH))
        else:
            stream.write(format_header(name, fps, nframes))
        stream.flush()
        _report(_fps_note(fps, name), notes)

    @property
    def frames_written(self) -> int:
        return self._count

    @property
    def header_offset(self) -> int | None:
        """Where the rewritable header starts in the stream (None: a declared count)."""
        return self._header_pos

    def header_text(self, count: int) -> str:
        """The rewritable header for ``count`` frames (the same length for every count)."""
        return format_header(self._name, self._fps, count, width=_COUNT_WIDTH)

    def sync_header(self) -> None:
        """Write the frame count so far into the header now, so that a file cut off by a
        crash still says how many frames it holds (rewritable streams; else nothing)."""
        if self._closed or self._header_pos is None:
            return
        end = self._stream.tell()
        self._stream.seek(self._header_pos)
        self._stream.write(self.header_text(self._count))
        self._stream.seek(end)
        self._stream.flush()

    def write(self, frame: FapFrame) -> None:
        """Append one frame (numbered by its position) and flush the stream."""
        if self._closed:
            raise FapFileError(
                "write() after close(): the header is already final",
                source=str(getattr(self._stream, "name", "<stream>")),
            )
        self._stream.write(format_frame(frame, self._count))
        self._count += 1
        self._stream.flush()

    def close(self) -> None:
        """Make the header's frame count final; idempotent. Leaves the stream open."""
        if self._closed:
            return
        self._closed = True
        if self._header_pos is not None:
            end = self._stream.tell()
            self._stream.seek(self._header_pos)
            self._stream.write(self.header_text(self._count))
            self._stream.seek(end)
            self._stream.flush()
        elif self._declared != self._count:
            raise FapFileError(
                f"the header declared {self._declared} frames but {self._count} were written",
                source=str(getattr(self._stream, "name", "<stream>")),
            )

    def __enter__(self) -> FapWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc_info: object) -> None:
        if exc_type is None:
            self.close()
            return
        # already failing: the header is still made final where it can be, but a frame count
        # short of the declared one must not replace the error that cut the writing short
        with contextlib.suppress(FapFileError):
            self.close()


def _can_rewrite(stream: TextIO) -> bool:
    try:
        seekable = stream.seekable()
    except (AttributeError, ValueError, OSError):
        return False
    mode = str(getattr(stream, "mode", ""))
    return bool(seekable) and "a" not in mode
