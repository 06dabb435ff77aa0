"""Rigid motion: head rotation about the top of the spine and eyeball rotations about pivots.

Composition (docs/ALGORITHM.md §10.3: no source gives the order; this is facecast's choice,
also what the compact operator tells viewers):

* head: ``R_head = R_yaw @ R_pitch @ R_roll`` (roll applied first), about the head pivot
  (``Fdp.head_pivot``, else FP 7.1), after the local deformation:
  ``v' = pivot + R_head (v + delta - pivot)``;
* eyes (in the head's frame, before the head turns): ``R_eye = R_yaw @ R_pitch`` about the
  eye's pivot, then a thrust of ``value x ES`` along +z (FAPs 27/28):
  ``v_eye = pivot_e + R_eye (v - pivot_e) + thrust``. Left eye = FAPs 23/25/27, right = 24/26/28.
  The thrust comes after the turn so that the eyeball turns about its own, moved centre
  (``pivot_e + thrust``): thrusting first would swing the centre sideways by
  ``thrust x sin(yaw)``. The head turns last, carrying every eyeball in its socket, so the
  thrust ends up along the head's forward axis.

Angles are ``sign x value x 1e-5`` rad about the FAP's axis (``Fap.axis``/``Fap.sign``), right-hand
rule on +x = face's left, +y up, +z out of the face. Displacements returned are always
final position - neutral position.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from protocol.faps import AU_RADIANS, Fapu, fap, fap_index
from protocol.rotations import axis_rotation
from server.core.operator import any_nonzero, rotate_displacements

log = logging.getLogger(__name__)

HEAD_FAPS = (50, 48, 49)
"""Head rotation FAPs in the order they are applied: roll, then pitch, then yaw."""

EYE_FAPS: dict[str, tuple[int, int, int]] = {
    "left_eye": (25, 23, 27),  # pitch, yaw (applied in this order), thrust
    "right_eye": (26, 24, 28),
}
_EYE_FAP_INDICES = np.array([fap_index(n) for t in EYE_FAPS.values() for n in t], dtype=np.int64)
_HEAD_FAP_INDICES = np.array([fap_index(n) for n in HEAD_FAPS], dtype=np.int64)
_RIGID_FAP_INDICES = np.concatenate([_HEAD_FAP_INDICES, _EYE_FAP_INDICES]).astype(np.int64)


# (axis, sign, 0-based index) per FAP: looked up once, not per frame.
_ROTATION_OF = {
    f.number: (int(f.axis), f.sign, f.index)
    for f in (fap(n) for n in (23, 24, 25, 26, 48, 49, 50))
    if f.axis is not None
}


def compose(fap_numbers: tuple[int, ...], values: NDArray[np.floating]) -> NDArray[np.float64]:
    """(3, 3) product of the rotations of ``fap_numbers`` applied in that order.

    ``values`` is the (68,) FAP vector (AU). The first FAP's rotation acts first, so it is the
    rightmost factor. Zero angles are skipped (a frame rarely turns about all three axes).
    """
    r: NDArray[np.float64] | None = None
    for n in fap_numbers:
        axis, sign, index = _ROTATION_OF[n]
        angle = sign * float(values[index]) * AU_RADIANS
        if angle:
            step = axis_rotation(axis, angle)
            r = step if r is None else step @ r
    return np.eye(3) if r is None else r


def head_rotation(values: NDArray[np.floating]) -> NDArray[np.float64]:
    """R_yaw @ R_pitch @ R_roll for a (68,) FAP vector."""
    return compose(HEAD_FAPS, values)


@dataclass(frozen=True, slots=True)
class EyePart:
    """An eyeball: vertices (N,) int64, pivot (3,) float64, and its (pitch, yaw, thrust) FAPs."""

    name: str
    vertices: NDArray[np.int64]
    pivot: NDArray[np.float64]
    faps: tuple[int, int, int]


class RigidMotion:
    """Applies head and eyeball rotations to a frame's local deformation, in place.

    Args:
        neutral: (V, 3) float32 neutral vertices, mesh units.
        head_pivot: (3,) centre of head rotation, mesh units.
        eyes: the face's eyeballs (may be empty).
        fapu: FAPU units (ES is used for eyeball thrust).
        face_id: for the one warning logged when eye FAPs arrive for a face without eyes.
    """

    def __init__(
        self,
        neutral: NDArray[np.float32],
        head_pivot: NDArray[np.floating],
        eyes: list[EyePart],
        fapu: dict[Fapu, float],
        face_id: str,
    ) -> None:
        self.neutral = neutral
        self.head_pivot = np.asarray(head_pivot, dtype=np.float64)
        self.eyes = list(eyes)
        self.es_unit = float(fapu.get(Fapu.ES, 0.0))
        self.face_id = face_id
        self._warned_no_eyes = False

    def active(self, values: NDArray[np.floating]) -> bool:
        """True if the frame has any non-zero rigid FAP."""
        return any_nonzero(values, _RIGID_FAP_INDICES)

    def eyes_active(self, values: NDArray[np.floating]) -> bool:
        """True if the frame turns or thrusts an eyeball."""
        return any_nonzero(values, _EYE_FAP_INDICES)

    def apply(self, values: NDArray[np.floating], out: NDArray[np.float32]) -> None:
        """Turn ``out`` (V, 3) float32 local deltas into final deltas for FAP vector ``values``."""
        if any_nonzero(values, _EYE_FAP_INDICES):
            if not self.eyes and not self._warned_no_eyes:
                # debug, once: a face without eyeballs is often so by design (the demo face,
                # a mask), and `fdp check` reports it where a user looks for it
                log.debug(
                    "face %s has no eyeball parts (left_eye/right_eye): eyeball FAPs 23-28 "
                    "are ignored",
                    self.face_id,
                )
                self._warned_no_eyes = True
            for eye in self.eyes:
                pitch, yaw, thrust = eye.faps
                rot = compose((pitch, yaw), values)
                rotate_displacements(self.neutral, out, rot, eye.pivot, eye.vertices)
                # After the turn: the pivot moves with the thrust (module docstring).
                shift = fap(thrust).sign * float(values[fap_index(thrust)]) * self.es_unit
                if shift:
                    out[eye.vertices, 2] += np.float32(shift)
        if any_nonzero(values, _HEAD_FAP_INDICES):
            rotate_displacements(self.neutral, out, head_rotation(values), self.head_pivot)
