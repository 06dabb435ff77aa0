"""The header line of a ``.fap`` file: ``<version> <name> <fps> <nframes>``, or its absence.

Real files have a name with spaces (read the version from the first token, fps and count from
the last two), a lone frame count (SEMAINE), no header at all (the first line is already a
mask), or version 2.0, whose values VREng alone reads as 20× FAPU (docs/FAP.md §2, §6). Each is a
:class:`~protocol.fapfile.quirks.Quirk`; a line that cannot be a header at all is an error.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from protocol.fapfile.lines import Line, LineSource
from protocol.fapfile.model import (
    DECIMAL_RE,
    HEADER_FPS_RANGE,
    INT_RE,
    STANDARD_VERSION,
    VRENG_V20_DIVISOR,
    FapHeader,
    finite_float,
)
from protocol.fapfile.quirks import Quirk, QuirkLog
from protocol.fapfile.values import check_mask

_COUNT_RE = re.compile(r"[+]?[0-9]{1,18}")
"""A header frame count: a whole number, as every reader parses it."""


@dataclass(frozen=True, slots=True)
class HeaderReading:
    """The header as read, and what every low-level value of the file is divided by (1, or
    :data:`~protocol.fapfile.model.VRENG_V20_DIVISOR` for a 2.0 file read the VREng way)."""

    header: FapHeader
    divisor: float = 1.0


def read_header(
    lines: LineSource, log: QuirkLog, *, default_fps: float, vreng_v20: bool
) -> HeaderReading:
    """Read the header, consuming only its line (none when the file starts with a mask)."""
    first = lines.next()
    if first is None:
        raise log.error(None, "the file is empty: expected a header 'version name fps nframes'")
    tokens = first.tokens
    if len(tokens) > 10 and all(INT_RE.fullmatch(t) for t in tokens):
        # No header: the first line is already a mask (SEMAINE example2.fap at HEAD).
        check_mask(first, log)
        lines.push_back(first)
        log.quirk(
            first.number,
            Quirk.NO_HEADER,
            f"no header line (the first line is a mask); assuming {default_fps:g} fps "
            "and an unknown frame count",
        )
        return HeaderReading(FapHeader("", "", default_fps, None, None))
    if len(tokens) < 4:
        return HeaderReading(_short_header(first, log, default_fps))
    return _full_header(first, log, vreng_v20)


def _short_header(first: Line, log: QuirkLog, default_fps: float) -> FapHeader:
    """A header of fewer than 4 tokens: ignored when it is numbers only, else an error."""
    tokens = first.tokens
    # Only numbers make a plausible truncated header (SEMAINE's lone "960"); anything else is
    # a file that is not FAP text at all (a few bytes of binary garbage).
    bad = next((t for t in tokens if finite_float(t) is None), None)
    if bad is not None:
        raise log.error(
            first.number,
            f"header {' '.join(tokens)[:80]!r}: {bad[:40]!r} is not a number; expected "
            "'version name fps nframes' (is this a .fap file?)",
        )
    log.quirk(
        first.number,
        Quirk.SHORT_HEADER,
        f"header {' '.join(tokens)!r} has {len(tokens)} token(s), expected "
        f"'version name fps nframes'; ignored, assuming {default_fps:g} fps and "
        "an unknown frame count",
    )
    return FapHeader("", "", default_fps, None, first.number)


def _full_header(first: Line, log: QuirkLog, vreng_v20: bool) -> HeaderReading:
    """A header of 4 or more tokens: version first, fps and frame count last."""
    tokens = first.tokens
    version, fps_token, count_token = tokens[0], tokens[-2], tokens[-1]
    name = " ".join(tokens[1:-2])
    if not DECIMAL_RE.fullmatch(version):
        raise log.error(
            first.number,
            f"header starts with {version!r}: expected a version number such as 2.1 "
            "(header 'version name fps nframes')",
        )
    fps = finite_float(fps_token)
    if fps is None or not HEADER_FPS_RANGE[0] <= fps <= HEADER_FPS_RANGE[1]:
        raise log.error(
            first.number,
            f"header frame rate {fps_token!r} (second-to-last token): expected "
            f"{HEADER_FPS_RANGE[0]:g} to {HEADER_FPS_RANGE[1]:g} frames per second",
        )
    if not _COUNT_RE.fullmatch(count_token):
        raise log.error(
            first.number,
            f"header frame count {count_token!r} (last token): expected a whole number",
        )
    if len(tokens) > 4:
        log.quirk(
            first.number,
            Quirk.HEADER_NAME_SPACES,
            f"header name {name!r} contains spaces; read the version from the first "
            "token and fps and frame count from the last two",
        )
    divisor = _version_divisor(first.number, version, log, vreng_v20)
    return HeaderReading(FapHeader(version, name, fps, int(count_token), first.number), divisor)


def _version_divisor(line: int, version: str, log: QuirkLog, vreng_v20: bool) -> float:
    """What the values of a file of ``version`` are divided by; other versions are quirks."""
    value = float(version)
    if value == 2.0:
        if vreng_v20:
            message = "version 2.0: values divided by 20 as VREng reads 2.0 files (vreng_v20 on)"
        else:
            message = (
                "version 2.0: values read as FAPU as written; only VREng reads 2.0 values "
                "as 20x larger (reader option vreng_v20, --vreng-v20, divides them by 20)"
            )
        log.quirk(line, Quirk.VERSION_2_0, message)
        return VRENG_V20_DIVISOR if vreng_v20 else 1.0
    if value != 2.1:
        log.quirk(
            line, Quirk.UNKNOWN_VERSION, f"unknown version {version!r}; read as {STANDARD_VERSION}"
        )
    return 1.0
