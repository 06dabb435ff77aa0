"""Reading ``.fap`` files: a lazy, quirk-tolerant reader and a whole-file convenience.

:class:`FapReader` iterates :class:`~protocol.frame.FapFrame` objects from any iterable of
lines (an open text file, ``io.StringIO``, a list); it never holds more than one frame. It
accepts every quirk of real files that docs/FAP.md §7 lists. Each repaired quirk is
reported once per file as a :class:`~protocol.fapfile.quirks.FapWarning` (``code`` is a
:class:`~protocol.fapfile.quirks.Quirk`; later occurrences are counted in
:attr:`FapReader.counts`); in strict mode the first quirk raises
:class:`~protocol.errors.FapFileError` instead. What cannot be read raises ``FapFileError``
naming ``source:line`` and what was expected. Strict mode therefore accepts exactly the
standard form that :func:`protocol.fapfile.writer.write_fap` produces.

The pieces: :mod:`protocol.fapfile.lines` (tokens, whitespace quirks),
:mod:`protocol.fapfile.header` and :mod:`protocol.fapfile.values` (mask and value lines).
"""

from __future__ import annotations

import io
import math
from collections.abc import Iterable, Iterator
from typing import TextIO

from protocol.errors import FapFileError
from protocol.fapfile.header import HeaderReading, read_header
from protocol.fapfile.lines import LineSource
from protocol.fapfile.model import DEFAULT_FPS, FapFile, FapHeader
from protocol.fapfile.quirks import FapWarning, Quirk, QuirkLog
from protocol.fapfile.values import parse_mask, parse_values
from protocol.files import SNIFF_BYTES, UTF16_TEXT, wrong_content
from protocol.frame import FapFrame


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
            by :data:`~protocol.fapfile.model.VRENG_V20_DIVISOR`. Off by default: only VREng
            gives 2.0 this meaning (docs/FAP.md §6), and its own 2.0 files are plausible as plain
            FAPU.
        default_fps: frame rate to assume when the file has no usable header.

    Attributes:
        warnings: one :class:`FapWarning` per quirk code met so far (the first occurrence).
        counts: how many times each quirk code occurred so far.
        frames_read: frames yielded so far.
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
        self._log = QuirkLog(source, strict)
        self.warnings: list[FapWarning] = self._log.warnings
        self.counts: dict[str, int] = self._log.counts
        self._lines = LineSource(lines, self._log)
        self._header: HeaderReading | None = None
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

    @property
    def header(self) -> FapHeader:
        """The header; reading it consumes only the lines up to the header."""
        return self._reading().header

    def __iter__(self) -> Iterator[FapFrame]:
        return self

    def __next__(self) -> FapFrame:
        return next(self._frames)

    def _reading(self) -> HeaderReading:
        if self._header is None:
            self._header = read_header(
                self._lines, self._log, default_fps=self.default_fps, vreng_v20=self.vreng_v20
            )
        return self._header

    def _read_frames(self) -> Iterator[FapFrame]:
        reading = self._reading()
        header = reading.header
        index = 0
        while True:
            mask_line = self._lines.next()
            if mask_line is None:
                break
            mask = parse_mask(mask_line, self._log)
            value_line = self._lines.next()
            if value_line is None:
                raise self._log.error(
                    mask_line.number,
                    "the file ends after this mask line: expected a value line "
                    "(frame number, then the masked FAPs' values)",
                )
            is_last = self._lines.peek() is None
            frame = parse_values(
                value_line,
                mask,
                index,
                header.fps,
                is_last=is_last,
                divisor=reading.divisor,
                log=self._log,
            )
            index += 1
            self.frames_read = index
            yield frame
        if header.declared_frames is not None and header.declared_frames != index:
            self._log.quirk(
                header.line,
                Quirk.FRAME_COUNT,
                f"the header declares {header.declared_frames} frames but the file has {index}",
            )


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
    if isinstance(data, bytes):
        check_fap_content(data[:SNIFF_BYTES], source)
    text = data.decode("utf-8", errors="replace") if isinstance(data, bytes) else data
    reader = FapReader(io.StringIO(text, newline=""), source, strict, vreng_v20=vreng_v20)
    frames = list(reader)
    return FapFile(reader.header, frames, reader.warnings, reader.counts)


def check_fap_content(head: bytes, source: str = "<fap>") -> None:
    """Refuse a file whose first bytes show another kind of file (an image, an archive, a
    video) before its header is read as text: the header error would not say what it is.

    Raises:
        FapFileError: ``"take.fap: is a PNG image, not a .fap animation; give ..."``.
    """
    wrong = wrong_content(
        head,
        "a .fap animation",
        "give an ASCII MPEG-4 .fap file (header 'version name fps nframes', then mask and value "
        "lines); a video or a track becomes one with facecast track",
    )
    if wrong is not None:  # text in the wrong encoding breaks at its first line, the header
        raise FapFileError(wrong, source=source, line=1 if wrong == UTF16_TEXT else None)
