"""Find the face and its orientation, then look at it from several sides (docs/FDP.md,
"Automatic tagging").

:func:`find_face` tries the 24 axis orientations (likely ones first). A plausible detection
(:func:`server.core.fdp.auto.orient.plausible`) is confirmed by looking again, square on in the
frame it gave and rolled 30° either way: two of those three must be plausible and agree with it,
or the next orientation is tried. :func:`consensus_views` then renders the confirmed frame
from :data:`VIEW_TURNS` and keeps the views that are plausible and agree with it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from protocol.rotations import axis_rotation
from server.core.fdp.auto.orient import (
    AGREE_DEGREES,
    angle_between,
    axis_rotations,
    face_frame,
    mean_frame,
    plausible,
    turned,
)
from server.core.fdp.auto.views import Detector, Scene, ViewResult, look
from server.errors import FdpError

SEARCH_SIZE = 320
"""Pixels of a search render (the face detector works on a 192² crop anyway)."""
VIEW_SIZE = 512
"""Pixels of a consensus render."""
VIEW_TURNS: tuple[tuple[float, float], ...] = (
    (0, 0), (-25, 0), (25, 0), (-12, 0), (12, 0), (0, -12), (0, 12), (-12, -10), (12, 10),
    (-12, 10), (12, -10),
)  # fmt: skip
"""(yaw, pitch) degrees of the consensus views around the face's frame: Face Mesh is best
within 30° of frontal, and several nearby views average its errors out."""

Progress = Callable[[str, int, int], None]


@dataclass(frozen=True, slots=True)
class Found:
    """The face's frame (3, 3 rows: left, up, front in mesh axes) and how it was found."""

    frame: NDArray[np.float64]
    orientations_tried: int
    rejected: int
    """Detections rejected as implausible (an upside-down reading, a face on the back)."""


def _frame_of(view: ViewResult | None, scene: Scene) -> NDArray[np.float64] | None:
    if view is None or not plausible(view, scene.vertices[scene.face]):
        return None
    return face_frame(view.points)


def find_face(scene: Scene, detect: Detector, progress: Progress) -> Found:
    """The face's frame, or :class:`FdpError` saying why none was found."""
    candidates = axis_rotations()
    detections = rejected = 0
    for n, rotation in enumerate(candidates, 1):
        progress("orient", n, len(candidates))
        view = look(scene, rotation, SEARCH_SIZE, detect)
        if view is None:
            continue
        detections += 1
        frame = _frame_of(view, scene)
        if frame is None:
            rejected += 1
            continue
        confirmed = _confirm(scene, frame, detect)
        if confirmed is not None:
            progress("orient", len(candidates), len(candidates))
            return Found(confirmed, n, rejected)
        rejected += 1
    if detections == 0:
        raise FdpError(
            f"no face found in any of the {len(candidates)} orientations tried: the mesh does not "
            "look like a face from any side (is the face hidden by hair, a helmet or a box, or "
            "is it not a head?); remove what covers the face, or tag it by hand"
        )
    raise FdpError(
        f"Face Mesh reported a face {detections} time(s) but none had a face's relief (nose "
        "tip in front, eyes recessed) or the views disagreed: upside-down or partial faces "
        "are rejected rather than tagged wrongly; turn the mesh so +y is up and +z is out of "
        "the face, or tag it by hand"
    )


def _confirm(
    scene: Scene, frame: NDArray[np.float64], detect: Detector
) -> NDArray[np.float64] | None:
    """The refined frame when two of three looks at ``frame`` (square on, rolled ±30°) agree."""
    frames = []
    for roll in (0.0, -30.0, 30.0):
        camera = axis_rotation(2, np.radians(roll)) @ frame
        seen = _frame_of(look(scene, camera, SEARCH_SIZE, detect), scene)
        if seen is not None and angle_between(seen, frame) < AGREE_DEGREES:
            frames.append(seen)
    if len(frames) < 2:
        return None
    return mean_frame(frames)


def consensus_views(
    scene: Scene, frame: NDArray[np.float64], detect: Detector, progress: Progress
) -> tuple[list[ViewResult], int]:
    """The views of :data:`VIEW_TURNS` that are plausible and agree with ``frame``, and how
    many were dropped."""
    kept: list[ViewResult] = []
    dropped = 0
    for n, (yaw, pitch) in enumerate(VIEW_TURNS, 1):
        progress("views", n - 1, len(VIEW_TURNS))
        view = look(scene, turned(frame, yaw, pitch), VIEW_SIZE, detect)
        seen = _frame_of(view, scene)
        if view is None or seen is None or angle_between(seen, frame) >= AGREE_DEGREES:
            dropped += 1
            continue
        kept.append(view)
    progress("views", len(VIEW_TURNS), len(VIEW_TURNS))
    if len(kept) < 3:
        raise FdpError(
            f"only {len(kept)} of {len(VIEW_TURNS)} views around the face found it the same "
            "way up: the face is too small, hidden or unlike a human face for a reliable "
            "tagging; tag it by hand"
        )
    return kept, dropped
