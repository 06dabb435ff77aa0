"""Writing ``.fap`` files in the standard form every player reads (docs/FAP.md §9).

:func:`write_fap` writes a whole file; :class:`FapWriter` appends frames to a stream one at a
time (a recorder, which does not know the frame count in advance). Both keep to what Xface's
and old Greta's parsers assume, listed at :func:`write_fap`.
"""

from __future__ import annotations

import contextlib
import logging
import math
import re
from collections.abc import Iterable
from typing import Final, TextIO

import numpy as np

from protocol.errors import FapFileError
from protocol.fapfile.model import STANDARD_VERSION
from protocol.fapfile.quirks import FapWarning
from protocol.frame import FapFrame

WRITER_FPS_ROUNDED: Final = "fps_rounded"
"""``code`` of the writer's note when it rounded the frame rate to an integer."""

_COUNT_WIDTH: Final = 10
"""Digits of the zero-padded frame count a rewritable header carries."""

_NAME_UNSAFE_RE: Final = re.compile(r"[\s#]+")

# Where the writer reports a rounded frame rate when its caller collects no notes.
_log = logging.getLogger(__name__)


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
    correctly, because it keeps to what both parsers assume (docs/FAP.md §9):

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
