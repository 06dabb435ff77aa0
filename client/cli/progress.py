"""Progress of a long step on stderr, drawn for where stderr goes.

On a terminal the line is redrawn in place (``\\r``), at most every :data:`TTY_PERIOD` seconds.
Anywhere else (a pipe, a log file, CI, ``docker logs``) a ``\\r`` does not go back: the
redraws pile up into one endless line. There each update is a plain line, at most one every
:data:`PLAIN_PERIOD` seconds, plus the first of a stage and its last (the ``final`` update, or the
latest one when :meth:`StderrProgress.end` is called or the next stage begins), so a log reads as a
short list. Every command's progress (track, fdp auto, weights, takes fetch, the camera, the
benches that fetch takes) goes through :class:`StderrProgress`.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import Final, TextIO

TTY_PERIOD: Final = 0.1
"""Seconds between redraws of a terminal's progress line."""

PLAIN_PERIOD: Final = 5.0
"""Seconds between plain progress lines where stderr is not a terminal."""


class StderrProgress:
    """One progress line: :meth:`update` it as work advances, :meth:`count` for ``done/total``.

    Args:
        stream: where to write (default: whatever ``sys.stderr`` is at each write).
        tty: draw in place (default: whether the stream is a terminal).
        clock: seconds, monotonic (tests pass their own).
    """

    def __init__(
        self,
        stream: TextIO | None = None,
        *,
        tty: bool | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._stream = stream
        self._tty = tty
        self._clock = clock
        self._last = -float("inf")
        self._stage: str | None = None
        self._open = False  # a terminal line drawn without its newline yet
        self._held: str | None = None  # a plain line not yet due, shown by end() or a new stage

    @property
    def stream(self) -> TextIO:
        return sys.stderr if self._stream is None else self._stream

    @property
    def tty(self) -> bool:
        if self._tty is None:
            isatty = getattr(self.stream, "isatty", None)
            return bool(isatty()) if isatty is not None else False
        return self._tty

    def update(self, text: str, *, stage: str | None = None, final: bool = False) -> None:
        """Show ``text`` if it is due: the first update of a ``stage``, the ``final`` one, or
        the period since the last one shown has passed."""
        now = self._clock()
        period = TTY_PERIOD if self.tty else PLAIN_PERIOD
        new_stage = stage != self._stage
        if not (final or new_stage or now - self._last >= period):
            self._held = None if self.tty else text
            return
        if new_stage:
            self.end()
        self._stage, self._last, self._held = stage, now, None
        out = self.stream
        if self.tty:
            out.write(f"\r{text}\x1b[K" + ("\n" if final else ""))
            self._open = not final
        else:
            out.write(text + "\n")
        out.flush()

    def count(self, stage: str, done: int, total: int, unit: str) -> None:
        """``"stage: done/total unit"`` (``done unit`` when the total is unknown, 0); the
        update with ``done >= total`` is the final one."""
        of = f"/{total}" if total else ""
        self.update(f"{stage}: {done}{of} {unit}", stage=stage, final=bool(total) and done >= total)

    def end(self) -> None:
        """End a terminal line left open, or write the last plain line that was not yet due,
        before other output is written (so a log always shows where a stage ended)."""
        if self._open:
            self.stream.write("\n")
            self._open = False
        elif self._held is not None:
            self.stream.write(self._held + "\n")
        else:
            return
        self._held = None
        self.stream.flush()
