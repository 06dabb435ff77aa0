"""Live tracking: landmark frames one at a time -> FAP frames (``facecast track video --camera N``).

The offline tracker sees the whole take and picks its neutral frame (docs/TRACKING.md §3); a
live one cannot wait, so, as the browser's capture page does, the first frame with a face is the
neutral face (relaxed, lips closed, eyes open), and :meth:`LiveTracker.set_neutral` takes the
next one instead. Each later frame goes through the model fit of docs/TRACKING.md §10 alone:
head pose on the stable landmarks, compensation into the canonical face's axes, bounded least
squares under the semantics, eyeball and head FAPs as offline, and the optional causal smoothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from client.tracking.faps_from_points import HEAD_FAPS, FapExtractor, measure_fapu
from client.tracking.headmotion import DegenerateFrame, HeadTracker, Method
from client.tracking.landmark_model import LandmarkModel, landmark_model
from client.tracking.landmarks import face_axes_of
from client.tracking.model_tracking import translation_mask
from client.tracking.solver import FapSolver
from client.tracking.sources import MEDIAPIPE_IRIS, LandmarkMap, shipped_map
from protocol.faps import NUM_FAPS
from protocol.feature_points import FeaturePoint
from protocol.frame import FapFrame
from protocol.semantics import FapSemantics

Array = NDArray[np.float64]
_CAMERA_TO_FACE = np.array([1.0, -1.0, -1.0])


@dataclass(slots=True)
class _Neutral:
    """What the neutral frame fixes."""

    tracker: HeadTracker
    r0: Array
    base: Array  # (N, 3) compensated neutral landmarks
    extractor: FapExtractor
    solver: FapSolver
    expected: NDArray[np.bool_]


class LiveTracker:
    """FAP frames from MediaPipe landmarks, one frame at a time (module doc).

    Args:
        semantics: the semantics the FAPs are chosen under.
        width, height: the video's frame size (landmarks are normalised to it).
        method: head-motion estimator.
        smoothing: causal exponential smoothing time constant, seconds (0: none).
    """

    def __init__(
        self,
        semantics: FapSemantics,
        width: int,
        height: int,
        *,
        method: Method = "kabsch",
        smoothing: float = 0.0,
        model: LandmarkModel | None = None,
        landmark_map: LandmarkMap | None = None,
    ) -> None:
        self.semantics = semantics
        self.scale = np.array([width, height, width], dtype=np.float64) * _CAMERA_TO_FACE
        self.method: Method = method
        self.smoothing = smoothing
        self.model = model or landmark_model()
        self.map = landmark_map or shipped_map("mediapipe")
        self._neutral: _Neutral | None = None
        self._last = np.zeros(NUM_FAPS)
        self._last_time: float | None = None
        self.frames = 0
        self.neutral_frame: int | None = None

    def set_neutral(self) -> None:
        """The next frame with a face becomes the neutral face."""
        self._neutral = None

    def _points(self, lm: Array) -> tuple[list[FeaturePoint], Array]:
        labels = [fp for fp, idx in self.map.points.items() if max(idx) < len(lm)]
        return labels, np.stack([lm[list(self.map.points[fp])].mean(axis=0) for fp in labels])

    def _start(self, lm: Array) -> _Neutral:
        stable = list(self.model.stable)
        r0 = face_axes_of(lm, self.model)
        tracker = HeadTracker(lm[stable], method=self.method, with_scale=True)
        base = lm @ r0.T
        labels, points = self._points(base)
        fapu0 = measure_fapu(dict(zip(labels, points, strict=True))).fapu0
        gaze = len(lm) > max(MEDIAPIPE_IRIS)
        extractor = FapExtractor(labels, points, fapu0, use_depth=False, gaze=gaze)
        fapu = {u: v / 1024.0 for u, v in fapu0.items()}
        solver = FapSolver(self.model.basis(self.semantics, fapu).reshape(-1, NUM_FAPS))
        expected = np.zeros(NUM_FAPS, dtype=np.bool_)
        expected[[n - 1 for n in (*solver.faps, *extractor.gaze_faps, *HEAD_FAPS)]] = True
        return _Neutral(tracker, r0, base, extractor, solver, expected)

    def push(self, landmarks: NDArray[np.floating] | None, timestamp: float) -> FapFrame | None:
        """The FAP frame of one video frame ((478, 3) normalised landmarks, None: no face),
        or None before the first face (nothing to send yet)."""
        number = self.frames
        self.frames += 1
        if landmarks is None or not np.all(np.isfinite(landmarks)):
            return self._frame(self._last, number, timestamp) if self._neutral else None
        lm = np.asarray(landmarks, dtype=np.float64) * self.scale
        if self._neutral is None:
            self._neutral = self._start(lm)
            self.neutral_frame = number
        n = self._neutral
        try:
            pose = n.tracker.solve(lm[list(self.model.stable)])
        except DegenerateFrame:
            return self._frame(self._last, number, timestamp)
        comp = pose.undo(lm) @ n.r0.T
        values = n.solver.solve((comp - n.base)[: self.model.vertex_count].reshape(-1))
        _, points = self._points(comp)
        row, mask = n.extractor.extract(points, n.r0 @ pose.rotation @ n.r0.T)
        moved = translation_mask()
        row[moved] = values[moved]
        lost = n.expected & ~mask & ~moved  # a closed eye holds its gaze
        row[lost] = self._last[lost]
        row = np.where(n.expected, row, 0.0)
        if self.smoothing > 0 and self._last_time is not None:
            dt = max(0.0, timestamp - self._last_time)
            row = self._last + (1.0 - math.exp(-dt / self.smoothing)) * (row - self._last)
        self._last, self._last_time = row, timestamp
        return self._frame(row, number, timestamp)

    def _frame(self, values: Array, number: int, timestamp: float) -> FapFrame:
        assert self._neutral is not None
        mask = self._neutral.expected.copy()
        return FapFrame(values.astype(np.float32), mask, number=number, timestamp=timestamp)
