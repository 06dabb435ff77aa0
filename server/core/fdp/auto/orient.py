"""Which way the head faces: the orientation search of ``fdp auto`` and its sanity checks.

A mesh may come with any up and front axis. :func:`axis_rotations` gives the 24 rotations
that map the mesh's axes onto the camera's (every choice of up and front axis), the likely ones
first (+y up / +z front, then +z up as Blender writes). Face Mesh then finds a face in
several of them, and some of those are false: turned upside down, it still reports a face,
with every point wrong (the eyes on the cheeks, the nose tip on the bridge, the mouth on the
forehead). :func:`plausible` rejects such a view by the face's relief, which no upside-down
reading keeps:

* the nose tip (landmark 4) is the front-most point of the face within half an eye distance;
* the eye corners are recessed behind the nose tip (by 0.3 of an eye distance at least), and
  behind the brows (105, 334).

Measured on the Greta head and the demo face rolled 0-270°: true readings have the tip within
0.02 of the front and the eyes 0.07-0.14 behind the brows; upside-down readings miss the tip by
0.07-0.33 or have the eyes in front of the brows.

A view that passes gives a face frame (:func:`face_frame`: the face's left, up and out of the
face, from the eye and mouth landmarks cast onto the surface). The frames of the passing views
must agree (:func:`agreeing`); the largest group of agreeing views wins.
"""

from __future__ import annotations

import itertools

import numpy as np
from numpy.typing import NDArray

from server.core.fdp.auto.views import ViewResult

LEFT_EYE = (263, 362)
RIGHT_EYE = (33, 133)
MOUTH = (61, 291)
NOSE_TIP = 4
BROWS = (105, 334)
TIP_GAP = 0.08
"""The nose tip landmark may lie at most this far (× the eye distance) behind the front-most
surface near it."""
EYE_RECESS = 0.3
"""The eye corners lie at least this far (× the eye distance) behind the nose tip."""
AGREE_DEGREES = 25.0
"""Two views agree on the face's orientation when their frames differ by less than this."""


def axis_rotations() -> list[NDArray[np.float64]]:
    """The 24 proper rotations mapping mesh axes to camera axes, likely ones first."""
    out: list[tuple[float, NDArray[np.float64]]] = []
    axes = np.eye(3)
    for up_i, front_i in itertools.permutations(range(3), 2):
        for up_s, front_s in itertools.product((1.0, -1.0), repeat=2):
            up, front = up_s * axes[up_i], front_s * axes[front_i]
            right = np.cross(up, front)
            rotation = np.stack([right, up, front])
            prior = {(1, 2): 0, (2, 1): 1}.get((up_i, front_i), 2) * 4
            prior += (up_s < 0) * 2 + (front_s < 0) + (up_i == 1 and up_s < 0) * 4
            out.append((prior, rotation))
    out.sort(key=lambda item: item[0])
    return [r for _, r in out]


def face_frame(points: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """(3, 3) rows: the face's left, up and front directions in mesh axes, from (478, 3)
    landmark surface points; None when the landmarks are degenerate."""
    left_eye = points[list(LEFT_EYE)].mean(axis=0)
    right_eye = points[list(RIGHT_EYE)].mean(axis=0)
    mouth = points[list(MOUTH)].mean(axis=0)
    left = left_eye - right_eye
    up = (left_eye + right_eye) / 2 - mouth
    if np.linalg.norm(left) < 1e-9 or np.linalg.norm(up) < 1e-9:
        return None
    left /= np.linalg.norm(left)
    front = np.cross(left, up)
    if np.linalg.norm(front) < 1e-9:
        return None
    front /= np.linalg.norm(front)
    up = np.cross(front, left)
    return np.stack([left, up, front])


def eye_distance(points: NDArray[np.float64]) -> float:
    """Distance between the eye centres of (478, 3) landmark points, mesh units."""
    return float(
        np.linalg.norm(points[list(LEFT_EYE)].mean(axis=0) - points[list(RIGHT_EYE)].mean(axis=0))
    )


def plausible(view: ViewResult, surface: NDArray[np.float64]) -> bool:
    """Whether ``view``'s face has a face's relief on the mesh whose (V, 3) ``surface``
    vertices it was cast onto (module docstring). Depths are along the face's own front axis,
    so the checks hold whatever the view's pitch."""
    points = view.points
    frame = face_frame(points)
    iod = eye_distance(points)
    if frame is None or iod <= 0:
        return False
    front = frame[2]
    depth = points @ front
    tip = depth[NOSE_TIP]
    near = np.linalg.norm(surface - points[NOSE_TIP], axis=1) < 0.5 * iod
    front_most = float((surface[near] @ front).max()) if near.any() else tip
    eyes = tip - depth[list(LEFT_EYE + RIGHT_EYE)].mean()
    brows = tip - depth[list(BROWS)].mean()
    return bool(front_most - tip < TIP_GAP * iod and eyes > EYE_RECESS * iod and eyes > brows)


def angle_between(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """Degrees of the rotation taking frame ``a`` (3, 3) to frame ``b``."""
    cos = (np.trace(a @ b.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def agreeing(frames: list[NDArray[np.float64]]) -> list[int]:
    """Indices of the largest group of ``frames`` within :data:`AGREE_DEGREES` of one of them."""
    best: list[int] = []
    for _i, centre in enumerate(frames):
        group = [j for j, f in enumerate(frames) if angle_between(centre, f) < AGREE_DEGREES]
        if len(group) > len(best):
            best = group
    return best


def mean_frame(frames: list[NDArray[np.float64]]) -> NDArray[np.float64]:
    """The rotation nearest the average of ``frames`` (3, 3 each): polar decomposition."""
    u, _, vt = np.linalg.svd(np.mean(frames, axis=0))
    r = u @ vt
    if np.linalg.det(r) < 0:
        u[:, -1] *= -1
        r = u @ vt
    return np.asarray(r, dtype=np.float64)


def turned(frame: NDArray[np.float64], yaw: float, pitch: float) -> NDArray[np.float64]:
    """The camera rotation looking at ``frame`` (face axes as rows) turned by ``yaw`` about the
    face's up and ``pitch`` about its left, degrees."""
    from protocol.rotations import axis_rotation

    turn = axis_rotation(0, np.radians(pitch)) @ axis_rotation(1, np.radians(yaw))
    return np.asarray(turn @ frame, dtype=np.float64)


AXIS_SNAP_DEGREES = 25.0
"""A face frame this close to an axis frame is taken to be that axis frame: modelled heads
are built along their axes, and the eye-to-mouth line tilts the measured frame by 5-10°."""


def snapped_frame(frame: NDArray[np.float64]) -> tuple[NDArray[np.float64], bool]:
    """The axis frame nearest ``frame`` (3, 3) when within :data:`AXIS_SNAP_DEGREES`, else
    ``frame``; and whether it was snapped. Rows: left, up, front in mesh axes."""
    best = min(axis_rotations(), key=lambda r: angle_between(r, frame))
    if angle_between(best, frame) < AXIS_SNAP_DEGREES:
        return best, True
    return frame, False
