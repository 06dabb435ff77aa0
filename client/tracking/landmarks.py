"""A landmark track in the canonical face's axes, with its head motion taken out
(docs/TRACKING.md §10.1).

For trackers that report the canonical face's vertices (MediaPipe Face Mesh), every landmark is
a point of the model (:mod:`client.tracking.landmark_model`), so the head motion and the face
axes come from the landmarks themselves:

* the head pose of frame f is the similarity (Kabsch with scale, or the paper's linear method,
  docs/TRACKING.md §2) mapping the neutral frame's stable landmarks (those that move least with
  expression) onto frame f's;
* the face axes are the canonical face's: ``R0`` is the rotation of the similarity taking the
  neutral frame's stable landmarks onto the canonical face's. So a performer whose neutral
  head leans forward is measured in the upright face's axes, the axes the server deforms in;
* every landmark is brought back to the neutral pose and into those axes:
  ``p̃ = R0 · Rᵀ (p − t) / s``, and ``Δ = p̃(f) − p̃(f0)``.

FAPU are measured on the compensated neutral frame through the feature-point map (docs/TRACKING.md
§4), in capture units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from client.errors import TrackingError
from client.tracking.faps_from_points import FapuMeasurement, measure_fapu
from client.tracking.headmotion import DegenerateFrame, HeadTracker, Method, RigidPose, fit_kabsch
from client.tracking.landmark_model import LandmarkModel
from client.tracking.sources import Track

Array = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class LandmarkTake:
    """A landmark track relative to its neutral frame, in the canonical face's axes.

    Attributes:
        neutral: the neutral frame's index.
        points: (F, N, 3) every landmark compensated (``p̃``), capture units; NaN rows where
            no face was found or the pose could not be fitted.
        displacements: (F, V, 3) ``p̃ − p̃(neutral)`` of the model's V vertices.
        fp_points: (F, K, 3) the track's feature points (``Track.labels``) compensated alike.
        poses: per frame the pose relative to the neutral frame (capture axes), None when
            not fitted.
        r0: (3, 3) capture axes -> the canonical face's axes.
        fapu: the FAPU0 measured on the compensated neutral frame and how.
        fit_rms: (F,) RMS residual of the head fit (capture units), NaN when not fitted.
        notes: frames whose pose could not be fitted, and why.
    """

    neutral: int
    points: Array
    displacements: Array
    fp_points: Array
    poses: list[RigidPose | None]
    r0: Array
    fapu: FapuMeasurement
    fit_rms: Array
    notes: tuple[str, ...]


def face_axes_of(neutral: Array, model: LandmarkModel) -> Array:
    """``R0`` (3, 3): the rotation of the similarity from the neutral frame's stable landmarks
    (capture units and axes) onto the canonical face's."""
    stable = list(model.stable)
    return fit_kabsch(neutral[stable], model.neutral[stable], with_scale=True).rotation


def _fit(tracker: HeadTracker, current: Array) -> tuple[RigidPose, float]:
    pose = tracker.solve(current)
    r = pose.apply(tracker.neutral) - current
    return pose, float(np.sqrt(np.mean(np.sum(r * r, axis=1))))


def compensate(
    track: Track, neutral: int, model: LandmarkModel, method: Method = "kabsch"
) -> LandmarkTake:
    """The take of ``track`` (which must carry ``landmarks``) relative to frame ``neutral``;
    the head poses by ``method`` (docs/TRACKING.md §2) on the stable landmarks."""
    lm = track.landmarks
    if lm is None or lm.shape[1] < model.vertex_count:
        raise TrackingError(
            f"{track.source}: the model fit needs the {model.vertex_count} landmarks of the "
            "canonical face (a MediaPipe Face Mesh track)"
        )
    stable = list(model.stable)
    base = lm[neutral]
    if not np.all(np.isfinite(base[stable])):
        raise TrackingError(f"frame {neutral} has no face: pick another --neutral")
    r0 = face_axes_of(base, model)
    tracker = HeadTracker(base[stable], method=method, with_scale=True)
    points = np.full(lm.shape, np.nan)
    fp_points = np.full(track.points.shape, np.nan)
    poses: list[RigidPose | None] = [None] * len(lm)
    rms = np.full(len(lm), np.nan)
    notes: list[str] = []
    for f in range(len(lm)):
        if not np.all(np.isfinite(lm[f, stable])):
            continue
        if f == neutral:
            pose, rms[f] = RigidPose.identity(), 0.0
        else:
            try:
                pose, rms[f] = _fit(tracker, lm[f, stable])
            except DegenerateFrame as exc:
                notes.append(f"frame {f}: {exc}")
                continue
        poses[f] = pose
        points[f] = pose.undo(lm[f]) @ r0.T
        fp_points[f] = pose.undo(track.points[f]) @ r0.T
    v = model.vertex_count
    displacements = points[:, :v] - points[neutral, :v]
    fapu = measure_fapu({fp: fp_points[neutral, i] for i, fp in enumerate(track.labels)})
    return LandmarkTake(
        neutral, points, displacements, fp_points, poses, r0, fapu, rms, tuple(notes)
    )
