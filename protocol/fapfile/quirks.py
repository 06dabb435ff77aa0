"""What real ``.fap`` files get wrong, and how the reader reports each repair.

Each :class:`Quirk` names a habit of a real tool (docs/FAP.md §7). The reader repairs them; a
:class:`QuirkLog` keeps one :class:`FapWarning` per quirk code (the first occurrence) and counts
the rest, or, in strict mode, turns the first quirk into a
:class:`~protocol.errors.FapFileError`, so that strict mode accepts exactly the standard form
:func:`protocol.fapfile.writer.write_fap` produces.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

from protocol.errors import FapFileError


class Quirk(StrEnum):
    """Deviations from the standard form that the reader repairs (the ``code`` of a warning).

    Each names a habit of a real tool (docs/FAP.md §7); the comment says which reader it breaks.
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


LAYOUT_ONLY: frozenset[str] = frozenset(
    {
        Quirk.COMMENT,
        Quirk.CRLF,
        Quirk.TAB,
        Quirk.TRAILING_SPACE,
        Quirk.BLANK_LINE,
        Quirk.NO_FINAL_NEWLINE,
        Quirk.HEADER_NAME_SPACES,
    }
)
"""Quirks of layout alone: repairing them changes no frame, value or rate. ``fap info`` lists
them (another tool may trip on them); a player need not (``replay`` says nothing of them)."""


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


@dataclass(slots=True)
class QuirkLog:
    """The diagnostics of reading one file: its errors, and the quirks repaired so far.

    Attributes:
        source: the name used in warnings and errors (usually the path).
        strict: raise on the first quirk instead of warning.
        warnings: one :class:`FapWarning` per quirk code met so far (the first occurrence).
        counts: how many times each quirk code occurred so far.
    """

    source: str
    strict: bool = False
    warnings: list[FapWarning] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)

    def error(self, line: int | None, message: str) -> FapFileError:
        """The error for what cannot be read, at ``source:line``."""
        return FapFileError(message, source=self.source, line=line)

    def quirk(self, line: int | None, code: Quirk, message: str) -> None:
        """Report a repaired quirk (raises :class:`FapFileError` in strict mode)."""
        seen = self.counts.get(code, 0)
        self.counts[code] = seen + 1
        if self.strict:
            raise self.error(
                line,
                f"{message} [{code}]; strict mode accepts only the standard form "
                "(convert the file to repair it)",
            )
        if seen == 0:
            self.warnings.append(FapWarning(self.source, line, code, message))
