"""A landmark track -> FAPs by the model fit over all its landmarks (docs/TRACKING.md §10).

1. every frame's landmarks are brought to the neutral pose and the canonical face's axes on the
   stable landmarks (:mod:`client.tracking.landmarks`); FAPU come from the neutral frame;
2. the translational FAPs are the bounded least-squares fit of all 468 landmark displacements
   by the server's deformation of the demo face under the semantics
   (:func:`~client.tracking.model_tracking.landmark_fit`);
3. the eyeball FAPs 23-26 (the irises, §6) and the head FAPs 48-50 (the pose, §5.4) are read as
   by the one-axis tracker, on the same compensated points.

Lost data as in §7: a frame without a face, or whose pose cannot be fitted, repeats the
previous frame's FAPs; a closed eye holds its gaze.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from client.errors import TrackingError
from client.tracking.faps_from_points import HEAD_FAPS
from client.tracking.headmotion import Method
from client.tracking.model_tracking import (
    extractor_of,
    landmark_fit,
    landmark_take,
    translation_mask,
)
from client.tracking.sources import Track
from client.tracking.summary import TrackSummary
from protocol.faps import NUM_FAPS
from protocol.semantics import FapSemantics

Array = NDArray[np.float64]
Progress = Callable[[int, int], None]


def _summary(track: Track, index: int, produced: NDArray[np.bool_], method: Method) -> TrackSummary:
    return TrackSummary(
        kind=track.kind,
        source=track.source,
        frames=len(track),
        fps=track.fps,
        method=f"{method} (with scale, on the stable landmarks)",
        neutral=index,
        neutral_reason="",
        fapu0={},
        units=track.units,
        produced=tuple(int(i) + 1 for i in np.flatnonzero(produced)),
        derived={},
        skipped={},
    )


def track_landmarks(
    track: Track,
    index: int,
    semantics: FapSemantics,
    method: Method = "kabsch",
    progress: Progress | None = None,
) -> tuple[Array, NDArray[np.bool_], TrackSummary]:
    """(F, 68) FAP values, the (68,) mask every frame carries and the summary."""
    take = landmark_take(track, index, method)
    fit = landmark_fit(take, semantics)
    extractor = extractor_of(track, take)
    if not fit.faps:
        raise TrackingError(
            f"{track.source}: the model moves no landmark with the measured FAPU "
            f"({'; '.join(take.fapu.notes)})"
        )
    moved = translation_mask()
    expected = np.zeros(NUM_FAPS, dtype=np.bool_)
    expected[[n - 1 for n in (*fit.faps, *extractor.gaze_faps, *HEAD_FAPS)]] = True
    summary = _summary(track, index, expected, method)
    summary.fapu0 = dict(take.fapu.fapu0)
    summary.skipped = {n: why for n, why in extractor.skipped.items() if not moved[n - 1]}
    summary.notes = [*track.notes, *take.fapu.notes, *take.notes[:5]]
    summary.model_points = f"{fit.coordinates // 3} landmarks"
    summary.model_rms = float(np.nanmedian(fit.rms)) if np.isfinite(fit.rms).any() else np.nan
    fitted = take.fit_rms[take.fit_rms > 0]
    summary.head_rms = float(np.median(fitted)) if fitted.size else float("nan")
    values = np.zeros((len(track), NUM_FAPS))
    last = np.zeros(NUM_FAPS)
    step = max(1, len(track) // 50)
    for f in range(len(track)):
        pose = take.poses[f]
        if pose is None:
            if track.landmarks is not None and not np.isfinite(track.landmarks[f]).any():
                summary.no_face.append(f)
            else:
                summary.head_held[f] = "the stable landmarks fix no pose"
            values[f] = last
        else:
            row, mask = extractor.extract(take.fp_points[f], take.r0 @ pose.rotation @ take.r0.T)
            row[moved] = fit.values[f, moved]
            lost = expected & ~mask & ~moved  # a closed eye holds its gaze
            row[lost] = last[lost]
            values[f] = np.where(expected, row, 0.0)
        last = values[f]
        if progress is not None and (f % step == 0 or f == len(track) - 1):
            progress(f + 1, len(track))
    return values, expected, summary
