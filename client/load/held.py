"""When a load step counts as *held at 30 fps*: the one rule both load generators judge by.

``facecast loadtest`` (:mod:`client.load`) and ``facecast bench fanout``
(:mod:`server.bench.fanout`) both ask of a step that the viewers got the frames a 30 fps
source sends, and that nearly all of them were there to get them:

* the median viewer's delivered fps (frames received in the measuring window / its length) is
  at least :data:`HELD_FPS` — or, when every viewer must hold (one viewer per session), no
  viewer is below it;
* at least :data:`HELD_FRACTION` of the viewers (all of them, when every viewer must hold) were
  receiving: at the window's end for the load test, for the whole window for the bench;
* optionally, p99 latency within a bound (the load test's ``--max-p99-ms``), and at least
  :data:`HELD_FRACTION` of the viewers without a frame-number gap and :data:`FRAMES_FRACTION`
  of the frames due received (the bench, which counts frames exactly).

A ramp's headline is its held prefix (:func:`held_prefix`): a server that failed at 500 viewers
is not reported as holding 1000 because the 1000 step then passed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

TARGET_FPS: Final = 30.0
"""The rate the steps are judged against (the demo's and the synthetic sources' rate)."""

HELD_FPS: Final = 29.5
"""Delivered fps a held step's viewers reach (half a frame a second of slack for timing)."""

HELD_FRACTION: Final = 0.99
"""Share of the viewers that must be receiving (and, where gaps are counted, without a gap)."""

FRAMES_FRACTION: Final = 0.98
"""Frames a held step's viewers received, at least, of the viewers x fps x window due."""


@dataclass(frozen=True, slots=True)
class StepFigures:
    """What the rule judges of one step.

    Attributes:
        viewers: viewers the step ran.
        receiving: viewers that were receiving (at the window's end, or for all of it).
        fps_median: the median viewer's delivered fps.
        below_held: viewers below :data:`HELD_FPS` (judged when every viewer must hold).
        latency_p99_ms: p99 source → viewer latency, milliseconds (None: no sample).
        without_gap: share of the viewers that saw no frame-number gap.
        frames, frames_due: frames the viewers received, and viewers x fps x window.
    """

    viewers: int
    receiving: int
    fps_median: float = 0.0
    below_held: int = 0
    latency_p99_ms: float | None = None
    without_gap: float = 1.0
    frames: float = 0.0
    frames_due: float = 0.0


@dataclass(frozen=True, slots=True)
class HeldRule:
    """The held rule, with the parts a generator measures switched on.

    Attributes:
        every_viewer: every viewer must hold and be receiving (one viewer per session), not
            the median viewer and :data:`HELD_FRACTION` of them.
        max_p99_ms: the bound on p99 latency, milliseconds (None: latency is not judged).
        count_frames: judge frame-number gaps and the frames due too.
    """

    every_viewer: bool = False
    max_p99_ms: float | None = None
    count_frames: bool = False

    def holds(self, step: StepFigures) -> bool:
        """Whether ``step`` was held (see the module doc)."""
        if self.every_viewer:
            fps_held = step.below_held == 0
            share = 1.0
        else:
            fps_held = step.fps_median >= HELD_FPS
            share = HELD_FRACTION
        held = fps_held and step.receiving >= share * step.viewers
        if self.max_p99_ms is not None:
            p99 = step.latency_p99_ms
            held = held and p99 is not None and p99 <= self.max_p99_ms
        if self.count_frames:
            held = (
                held
                and step.without_gap >= HELD_FRACTION
                and step.frames >= FRAMES_FRACTION * step.frames_due
            )
        return bool(held)


def held_prefix(steps: Sequence[Mapping[str, Any]], key: str = "viewers") -> int | None:
    """The largest ``step[key]`` such that every step with ``step[key]`` <= it held, or None
    when the smallest did not (a pass after a failure is noise, not capacity)."""
    best: int | None = None
    for step in sorted(steps, key=lambda s: int(s[key])):
        if not step["held"]:
            break
        best = int(step[key])
    return best
