"""The built-in demo animation: a 12-second loop of FAP frames, a pure function of time.

In one loop the face speaks a short phrase (viseme stream with jaw and lip motion), raises its
brows while speaking, turns its head to its left and back with the eyes leading, blinks (once
as a double blink), frowns briefly, then smiles. Every frame carries the same set of FAPs, so
each frame fully defines the pose. Values are in FAP units (see :mod:`protocol.faps`);
amplitudes stay well inside the MPEG-4 ranges.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Final

import numpy as np

from protocol.faps import NUM_FAPS, fap_index
from protocol.frame import FapFrame, Viseme

if TYPE_CHECKING:
    from server.hub.hub import Hub

log = logging.getLogger(__name__)

PERIOD: Final = 12.0
"""Loop length, seconds."""

BLINKS: Final = (1.3, 4.1, 6.0, 6.32, 9.2, 11.1)
"""Blink start times within the loop, seconds (6.0 and 6.32 form a double blink)."""
BLINK_SECONDS: Final = 0.18

# The phrase: (viseme id, seconds). Ids are MPEG-4 visemes (0 sil, 1 PP, 2 FF, 4 DD, 5 kk,
# 7 SS, 8 nn, 9 RR, 10 aa, 11 E, 12 ih, 13 oh, 14 ou).
PHRASE: Final = (
    (0, 0.50),
    (8, 0.12),
    (11, 0.16),
    (8, 0.10),
    (13, 0.22),  # "hello"
    (0, 0.20),
    (14, 0.14),
    (11, 0.14),
    (9, 0.10),
    (8, 0.10),
    (4, 0.10),  # "welcome"
    (0, 0.12),
    (4, 0.10),
    (14, 0.16),  # "to"
    (0, 0.12),
    (2, 0.12),
    (11, 0.18),
    (7, 0.12),
    (5, 0.10),
    (10, 0.22),
    (7, 0.12),
    (4, 0.10),  # "facecast"
    (0, 0.30),
    (1, 0.10),
    (10, 0.20),
    (12, 0.16),
    (7, 0.14),  # "bye-ish"
)
PHRASE_START: Final = 0.3

# How far each viseme opens the jaw (0..1) and spreads (+) or rounds (-) the lips.
_JAW_OPEN: Final = {
    0: 0.0,
    1: 0.0,
    2: 0.12,
    4: 0.3,
    5: 0.35,
    7: 0.2,
    8: 0.3,
    9: 0.35,
    10: 1.0,
    11: 0.65,
    12: 0.45,
    13: 0.8,
    14: 0.4,
}
_SPREAD: Final = {
    0: 0.0,
    1: 0.0,
    2: 0.1,
    4: 0.2,
    5: 0.1,
    7: 0.5,
    8: 0.2,
    9: -0.3,
    10: 0.2,
    11: 0.6,
    12: 0.7,
    13: -0.6,
    14: -1.0,
}

JAW_MAX: Final = 520.0  # MNS units (~half the mouth-nose separation)
LID_CLOSED: Final = 1024.0  # IRISD units: the top lid travels one iris diameter
HEAD_YAW_MAX: Final = 0.32  # radians
FAPS_USED: Final = (
    3,
    4,
    5,
    6,
    7,
    12,
    13,
    16,
    17,
    19,
    20,
    21,
    22,
    23,
    24,
    31,
    32,
    33,
    34,
    35,
    36,
    37,
    38,
    41,
    42,
    48,
    49,
    50,
    53,
    54,
    59,
    60,
)


def _smooth(x: float) -> float:
    """Smoothstep on [0, 1], clamped."""
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def _window(t: float, start: float, end: float, ramp: float) -> float:
    """0 outside [start, end], 1 inside, smooth ramps of ``ramp`` seconds at both ends."""
    return _smooth((t - start) / ramp) * _smooth((end - t) / ramp)


def _bump(x: float) -> float:
    """sin²(πx) on [0, 1], else 0: a blink's closure profile."""
    return math.sin(math.pi * x) ** 2 if 0.0 <= x <= 1.0 else 0.0


@dataclass(frozen=True, slots=True)
class _Syllable:
    viseme: int
    start: float
    end: float


def _timeline() -> tuple[_Syllable, ...]:
    out = []
    t = PHRASE_START
    for viseme, seconds in PHRASE:
        out.append(_Syllable(viseme, t, t + seconds))
        t += seconds
    return tuple(out)


_SYLLABLES: Final = _timeline()
SPEECH_END: Final = _SYLLABLES[-1].end


def _speech(t: float) -> tuple[int, int, float]:
    """(current viseme, next viseme, weight of current 0..1) at loop time ``t``."""
    for i, syl in enumerate(_SYLLABLES):
        if syl.start <= t < syl.end:
            nxt = _SYLLABLES[i + 1].viseme if i + 1 < len(_SYLLABLES) else 0
            # Coarticulation: the second half of each syllable blends towards the next one.
            x = (t - syl.start) / (syl.end - syl.start)
            return syl.viseme, nxt, 1.0 - 0.5 * _smooth((x - 0.5) * 2.0)
    return 0, 0, 1.0


class DemoAnimation:
    """The demo loop sampled at ``fps``; :meth:`frame` is deterministic in its argument."""

    def __init__(self, fps: float = 30.0) -> None:
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        self.fps = fps
        self._mask = np.zeros(NUM_FAPS, dtype=np.bool_)
        for n in FAPS_USED:
            self._mask[fap_index(n)] = True

    def frame(self, number: int) -> FapFrame:
        """Frame ``number`` (time ``number / fps``), numbered and timestamped as such."""
        t = number / self.fps
        return self.frame_at(t, number=number)

    def frame_at(self, t: float, *, number: int = 0) -> FapFrame:
        u = t % PERIOD
        f: dict[int, float] = {}

        # Speech: jaw and lips follow the viseme stream.
        v1, v2, w = _speech(u)
        jaw = w * _JAW_OPEN[v1] + (1.0 - w) * _JAW_OPEN[v2]
        spread = w * _SPREAD[v1] + (1.0 - w) * _SPREAD[v2]
        f[3] = JAW_MAX * jaw
        f[4] = 60.0 * jaw  # upper lip drops a little with the jaw
        f[5] = -120.0 * jaw  # lower lip goes down with the jaw (raise is negative)
        rounding = max(-spread, 0.0)
        f[16] = 220.0 * rounding  # lips push forward when rounded
        f[17] = 180.0 * rounding
        stretch = 90.0 * spread

        # Smile at the end of the loop, frown in the middle.
        smile = _window(u, 8.4, 11.4, 0.5)
        frown = _window(u, 6.8, 7.9, 0.3)
        corner_up = 260.0 * smile - 60.0 * frown
        f[12] = f[13] = f[59] = f[60] = corner_up
        f[6] = f[7] = f[53] = f[54] = stretch + 140.0 * smile
        f[41] = f[42] = 160.0 * smile

        # Brows: up while speaking emphatically, inner brows down and squeezed in the frown.
        raise_ = 260.0 * _window(u, 1.6, 3.4, 0.35) + 120.0 * _window(u, 4.6, 5.4, 0.2)
        f[31] = f[32] = raise_ - 180.0 * frown
        f[33] = f[34] = raise_ - 60.0 * frown
        f[35] = f[36] = 0.8 * raise_
        f[37] = f[38] = 90.0 * frown

        # Blinks: top lids close fully, bottom lids rise a little.
        closure = max(_bump((u - s) / BLINK_SECONDS) for s in BLINKS)
        f[19] = f[20] = LID_CLOSED * closure
        f[21] = f[22] = 160.0 * closure

        # Head turn to the face's left and back; eyes lead the head by 0.15 s.
        turn = _window(u, 3.6, 6.4, 0.9)
        lead = _window(u + 0.15, 3.6, 6.4, 0.9)
        f[49] = HEAD_YAW_MAX * turn / 1e-5
        f[48] = 0.04 * math.sin(2.0 * math.pi * u / 3.0) / 1e-5  # a slow nod
        f[50] = 0.03 * math.sin(2.0 * math.pi * u / PERIOD) / 1e-5
        eyes = 0.12 * (lead - turn) / 1e-5
        f[23] = f[24] = eyes

        values = np.zeros(NUM_FAPS, dtype=np.float32)
        for n, value in f.items():
            values[fap_index(n)] = value
        viseme = Viseme(v1, v2, round(63 * w))
        return FapFrame(values, self._mask.copy(), viseme, None, number, t)


async def drive(hub: Hub, session: str, animation: DemoAnimation) -> None:
    """Publish the demo into ``session`` at ``animation.fps`` until cancelled.

    Paced on monotonic deadlines (no drift); after a stall it skips ahead rather than bursting.
    The demo holds a preemptible lease: a live source for the same session takes over, and the
    demo resumes when that source leaves.
    """
    from server.hub.hub import HubFullError, SessionBusyError

    period = 1.0 / animation.fps
    start = time.monotonic()
    lease = None
    number = -1
    full = False
    while True:
        now = time.monotonic()
        # A timer may fire a little before its deadline (uvloop rounds to whole milliseconds):
        # the next frame is then due, not the one just sent again.
        number = max(number + 1, int((now - start) / period))
        if lease is None or not lease.active:
            try:
                lease = hub.attach_source(session, animation.fps, peer="builtin", preemptible=True)
            except SessionBusyError:
                lease = None
            except HubFullError as exc:
                # Every slot holds a busy session: wait for one to free up, on every tick.
                lease = None
                if not full:
                    log.warning("demo paused in session %s: %s", session, exc)
                full = True
            else:
                if full:
                    log.info("demo resumed in session %s", session)
                full = False
        if lease is not None and lease.active:
            frame = animation.frame(number)
            # Stamp the capture time on the wall clock, as a live source does, so that viewers
            # can measure source-to-viewer latency; frame() itself stays deterministic.
            frame.timestamp = time.time()
            hub.publish(lease, frame, now)
        deadline = start + (number + 1) * period
        await asyncio.sleep(max(0.0, deadline - time.monotonic()))
