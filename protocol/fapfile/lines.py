"""The lines of a ``.fap`` file that carry tokens, with the whitespace quirks reported.

A :class:`LineSource` pulls one raw line at a time from any iterable of text lines (an open
file, ``io.StringIO``, a list) and yields :class:`Line` tokens, with one line of look-ahead, so
a file of any length is read in constant memory. Comments, CRLF/CR endings, TABs, trailing
whitespace, blank lines, a missing final newline and a UTF-8 byte-order mark are repaired and
reported (:class:`~protocol.fapfile.quirks.Quirk`).

Pass lines with their terminators (``open(path, encoding="utf-8", newline="")`` keeps CRLF
visible; text-mode files opened the default way translate it silently, which only hides the
``crlf`` quirk).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Final

from protocol.errors import FapFileError
from protocol.fapfile.quirks import Quirk, QuirkLog

COMMENT_RE: Final = re.compile(r"(?:^|\s)#")
"""GC's reader skips any *token* that starts with '#', to the end of the line."""


@dataclass(frozen=True, slots=True)
class Line:
    """A line's 1-based number in the file and its whitespace-separated tokens."""

    number: int
    tokens: list[str]


def strip_terminator(raw: str) -> tuple[str, str]:
    """(the text, its terminator: ``"\\r\\n"``, ``"\\n"``, ``"\\r"`` or ``""``)."""
    if raw.endswith("\r\n"):
        return raw[:-2], "\r\n"
    if raw.endswith(("\n", "\r")):
        return raw[:-1], raw[-1]
    return raw, ""


class LineSource:
    """The significant lines of ``lines``, each read when asked for.

    Args:
        lines: the file's lines, preferably with their terminators.
        log: where quirks and errors are reported (its ``source`` names the file).
    """

    def __init__(self, lines: Iterable[str], log: QuirkLog) -> None:
        self._raw = iter(lines)
        self._log = log
        self._significant = self._significant_lines()
        self._pending: Line | None = None
        self._exhausted = False

    def next(self) -> Line | None:
        """The next significant line, or None at the end of the file."""
        if self._pending is not None:
            pending, self._pending = self._pending, None
            return pending
        if self._exhausted:
            return None
        line = next(self._significant, None)
        if line is None:
            self._exhausted = True
        return line

    def peek(self) -> Line | None:
        """The line :meth:`next` returns next, without consuming it."""
        if self._pending is None:
            self._pending = self.next()
        return self._pending

    def push_back(self, line: Line) -> None:
        """Return ``line`` (just read) to be read again by :meth:`next`."""
        self._pending = line

    def _significant_lines(self) -> Iterator[Line]:
        """Lines that carry tokens, with comments and whitespace quirks reported."""
        log = self._log
        number = 0
        terminated_any = False
        unterminated: int | None = None
        while True:
            try:
                raw = next(self._raw)
            except StopIteration:
                break
            except UnicodeDecodeError as exc:
                raise undecodable(log, number, exc) from exc
            if not isinstance(raw, str):
                raise log.error(number + 1, f"expected text lines, got {type(raw).__name__}")
            number += 1
            text, terminator = strip_terminator(raw)
            if number == 1 and text.startswith("\ufeff"):
                text = text[1:]  # a UTF-8 byte-order mark (Windows editors) is not content
            unterminated = None if terminator else number
            if terminator:
                terminated_any = True
                if terminator != "\n":
                    log.quirk(number, Quirk.CRLF, "line ends in CRLF or CR; read as LF")
            tokens = _tokens(log, number, text)
            if tokens:
                yield Line(number, tokens)
        # Only a file whose other lines carry terminators lacks a final newline; a caller
        # handing lines without any terminators (a list, splitlines()) gets no warning.
        if unterminated is not None and terminated_any:
            log.quirk(unterminated, Quirk.NO_FINAL_NEWLINE, "the last line has no newline")


def _tokens(log: QuirkLog, number: int, text: str) -> list[str]:
    """The tokens of line ``number`` (terminator stripped), its quirks reported."""
    match = COMMENT_RE.search(text)
    if match is not None:
        code = text[: match.end() - 1]
        log.quirk(
            number,
            Quirk.COMMENT,
            "'#' comment skipped (Xface and Greta Java cannot read comments)",
        )
    else:
        code = text
        if code and code != code.rstrip():
            log.quirk(number, Quirk.TRAILING_SPACE, "trailing whitespace ignored")
    if "\t" in code:
        log.quirk(number, Quirk.TAB, "TAB separators read as spaces")
    tokens = code.split()
    if not tokens and match is None:
        log.quirk(number, Quirk.BLANK_LINE, "blank line skipped")
    return tokens


def undecodable(log: QuirkLog, lines_read: int, exc: UnicodeDecodeError) -> FapFileError:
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
    return log.error(
        line,
        f"the file is not {exc.encoding.upper()} text ({bad} cannot be decoded: "
        f"{exc.reason}); convert it to UTF-8, or read its bytes with read_fap, which "
        "replaces undecodable bytes",
    )
