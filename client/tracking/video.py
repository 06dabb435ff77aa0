"""A video file -> MediaPipe Face Mesh landmarks -> a :class:`~client.tracking.sources.Track`.

``facecast track video FILE.mp4`` (docs/TRACKING.md §1.5): every frame, in order, through one
:class:`~client.tracking.facemesh.FaceMesh` with :data:`~client.tracking.facemesh.VIDEO_SETTINGS`
(each frame seeded by the last, as MediaPipe's own video mode does), at the container's own
timestamps, so a variable-frame-rate file keeps its real timing. ``--npz`` keeps the landmarks in
the layout every MediaPipe track of this project has (``landmarks``, ``fps``, ``width``,
``height``, ``timestamps``, ``source``, ``tracker``, ``units``), which ``facecast track
mediapipe``, ``bench capture`` and ``calibrate`` read.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from client.errors import TrackingError
from client.tracking.facemesh import (
    LANDMARKS,
    TRACKER_NAME,
    UNITS,
    VIDEO_SETTINGS,
    FaceMesh,
    open_video,
    video_frames,
)
from client.tracking.sources import Track, mediapipe_track
from protocol.files import missing_file

Progress = Callable[[int, int], None]
"""``progress(done, total)``: frames tracked and the container's frame count (0 if unknown)."""


@dataclass(frozen=True, slots=True)
class VideoLandmarks:
    """What Face Mesh found in a video.

    Attributes:
        landmarks: (F, 478, 3) float32 normalised image coordinates (NaN rows: no face).
        timestamps: (F,) float64 seconds, the container's presentation times.
        fps: the container's nominal frame rate.
        width, height: frame size in pixels.
        source: what the video was.
    """

    landmarks: NDArray[np.float32]
    timestamps: NDArray[np.float64]
    fps: float
    width: int
    height: int
    source: str

    @property
    def faces(self) -> int:
        """Frames with a face."""
        return int(np.isfinite(self.landmarks[:, 0, 0]).sum())

    def track(self) -> Track:
        """The landmarks as a MediaPipe :class:`Track` (real timestamps)."""
        return mediapipe_track(
            self.landmarks.astype(np.float64),
            self.fps,
            float(self.width),
            float(self.height),
            source=self.source,
            timestamps=self.timestamps,
        )

    def save(self, path: str | Path) -> None:
        """Write the ``.npz`` layout of the module doc (compressed)."""
        with Path(path).open("wb") as fh:
            np.savez_compressed(
                fh,
                landmarks=self.landmarks,
                fps=np.float32(self.fps),
                width=np.int64(self.width),
                height=np.int64(self.height),
                source=np.str_(self.source),
                tracker=np.str_(TRACKER_NAME),
                units=np.str_(UNITS),
                timestamps=self.timestamps,
            )


def _fps(nominal: float, stamps: NDArray[np.float64]) -> float:
    """The container's rate, or the mean rate of the timestamps when it gives none."""
    if nominal > 0 and math.isfinite(nominal):
        return nominal
    if len(stamps) > 1 and stamps[-1] > stamps[0]:
        return float((len(stamps) - 1) / (stamps[-1] - stamps[0]))
    return 30.0


def track_video(
    path: str | Path,
    *,
    source: str | None = None,
    max_frames: int | None = None,
    progress: Progress | None = None,
) -> VideoLandmarks:
    """Face Mesh landmarks of every frame of a video file (module doc)."""
    p = Path(path)
    if not p.is_file():
        raise TrackingError(f"{p}: {missing_file(p, 'video file')}")
    capture, info = open_video(str(p))
    rows: list[NDArray[np.float32]] = []
    stamps: list[float] = []
    empty = np.full((LANDMARKS, 3), np.nan, dtype=np.float32)
    step = max(1, info.frames // 100) if info.frames else 50
    with FaceMesh(VIDEO_SETTINGS) as mesh:
        for stamp, rgb in video_frames(capture):
            found = mesh.landmarks(rgb)
            rows.append(empty if found is None else found)
            stamps.append(stamp)
            if progress is not None and len(rows) % step == 0:
                progress(len(rows), info.frames)
            if max_frames is not None and len(rows) >= max_frames:
                break
    capture.release()
    if not rows:
        raise TrackingError(f"{p}: no frame could be read from the video")
    if progress is not None:
        progress(len(rows), len(rows))
    times = np.asarray(stamps, dtype=np.float64)
    return VideoLandmarks(
        landmarks=np.stack(rows),
        timestamps=times - times[0],
        fps=_fps(info.fps, times),
        width=info.width,
        height=info.height,
        source=source or str(p),
    )
