"""The ``.fap`` format (docs/FAP.md §1-§6): its constants, and the header and file a reader returns.

The format, as Xface, old Greta (C++), Greta (Java) and VREng write it::

    <version> <name> <fps> <nframes>      header
    <m1> ... <m68>                        mask line: 68 tokens 0/1, FAP 1..68
    <frame> <values of the masked FAPs>   value line
    ...                                   a mask line and a value line per frame

Values are integers in FAPU (AU for rotations). A masked FAP 1 (viseme) takes
:data:`VISEME_FIELDS` fields ``select1 select2 blend define``; a masked FAP 2 (expression) takes
:data:`EXPRESSION_FIELDS` fields ``select1 intensity1 select2 intensity2 init_face define``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Final

from protocol.fapfile.quirks import FapWarning
from protocol.frame import FapFrame

STANDARD_VERSION: Final = "2.1"
"""The version the writer puts in the header (what Xface, old Greta and Greta Java write)."""

DEFAULT_FPS: Final = 25.0
"""Frame rate assumed when a file has no usable header: every real 2.1 file uses 25 fps."""

VRENG_V20_DIVISOR: Final = 20.0
"""VREng divides version-2.0 FAP values by this (``FAPV20_DIV``); no other tool does."""

HEADER_FPS_RANGE: Final = (1e-3, 1e6)
"""Frame rates a header may give: beyond them ``index / fps`` timestamps overflow or collapse."""

VISEME_FIELDS: Final = 4
EXPRESSION_FIELDS: Final = 6

INT_RE: Final = re.compile(r"[+-]?[0-9]+")
"""An integer token, as every reader of the format accepts it."""

DECIMAL_RE: Final = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
"""A decimal number token (what Xface writes for values; the header's version and fps)."""


def finite_float(token: str) -> float | None:
    """The value of a decimal token when it is finite, else None."""
    if not DECIMAL_RE.fullmatch(token):
        return None
    value = float(token)
    return value if math.isfinite(value) else None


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
    """A whole ``.fap`` file in memory (see :func:`protocol.fapfile.reader.read_fap`)."""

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
