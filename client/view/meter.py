"""What a view of a session saw: the frame rate and latency of the frames shown, the face to
draw them on, and the summary a viewing run ends with.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from client.errors import ClientError
from client.geometry import Geometry
from client.viewer import ViewerUpdate


@dataclass(slots=True)
class RateMeter:
    """Frames per second and latency over a sliding window of recent receipts.

    Latency is source → viewer when the frame carries a Unix source stamp, else server →
    viewer; a compact frame from a source without a Unix stamp has neither and counts for the
    rate only.
    """

    window: float = 2.0
    _times: deque[float] = field(default_factory=lambda: deque(maxlen=4096))
    _latency: deque[float] = field(default_factory=lambda: deque(maxlen=4096))

    def add(self, update: ViewerUpdate) -> None:
        # the monotonic receipt time: a wall-clock step must not empty or double the window
        at = update.received_mono or update.received_at
        self._times.append(at)
        latency = update.latency if update.latency is not None else update.server_latency
        self._latency.append(math.nan if latency is None else latency)
        cutoff = at - self.window
        while self._times and self._times[0] < cutoff:
            self._times.popleft()
            self._latency.popleft()

    @property
    def fps(self) -> float:
        if len(self._times) < 2:
            return 0.0
        span = self._times[-1] - self._times[0]
        return (len(self._times) - 1) / span if span > 0 else 0.0

    def latency_ms(self, q: float = 50.0) -> float:
        """Latency percentile ``q`` over the window, milliseconds (NaN without a measured one)."""
        samples = np.fromiter(self._latency, dtype=np.float64)
        samples = samples[np.isfinite(samples)]
        if not samples.size:
            return math.nan
        return float(np.percentile(samples, q)) * 1e3


@dataclass(frozen=True, slots=True)
class ViewResult:
    """What a viewing run saw."""

    frames: int
    gaps: int
    reconnects: int
    fps: float
    latency_p50_ms: float
    latency_p95_ms: float
    last_number: int | None
    snapshot: str | None

    compact: bool = False

    def summary(self) -> str:
        if math.isnan(self.latency_p50_ms):
            latency = "latency n/a"
        else:
            latency = f"latency p50 {self.latency_p50_ms:.1f} ms p95 {self.latency_p95_ms:.1f} ms"
        mode = " (compact)" if self.compact else ""
        return (
            f"{self.frames} frames{mode}, {self.fps:.1f} fps, {latency}, {self.gaps} gaps, "
            f"{self.reconnects} reconnects"
        )


def pose(geometry: Geometry, update: ViewerUpdate | None) -> NDArray[np.float32]:
    """(V, 3) float32 posed vertices, mesh units; ``update`` must be for ``geometry``'s face."""
    if update is None or update.deltas is None:
        return geometry.vertices
    if update.deltas.shape != geometry.vertices.shape:
        raise ClientError(
            f"frame {update.number} is for {len(update.deltas)} vertices (face {update.mesh!r}) "
            f"but the geometry is face {geometry.mesh!r} with {len(geometry.vertices)}"
        )
    return geometry.vertices + update.deltas


def face_changed(geometry: Geometry, update: ViewerUpdate) -> bool:
    """A reconnect brought another face (its mesh id or vertex count differs)."""
    return bool(update.mesh and update.mesh != geometry.mesh) or (
        update.deltas is not None and len(update.deltas) != len(geometry.vertices)
    )
