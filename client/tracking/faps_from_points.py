"""FAPs from head-motion-compensated feature points (docs/TRACKING.md §4-§6).

Conventions (shared with the server's deformer):

* Face axes: right-handed, +x the face's own left, +y up, +z out of the face. Captured points
  are brought into them by a fixed rotation ``R0`` (:func:`face_axes`), measured on the neutral
  frame, so markers may be recorded in any lab frame (a Vicon z-up room, a camera's y-down axes).
* Compensation: ``p̃ = R0 · Rᵀ (p' − t) / s``; ``Δ = p̃(f) − p̃(f0)``.
* A translational FAP k moves one feature point along one axis, so
  ``FAP_k = sign_k · Δ_FP(k)[axis_k] / (FAPU0_k / 1024)`` with axis, sign, FAPU and FP from
  :data:`protocol.faps.FAPS`. Unidirectional FAPs (3, 14, 41, 42) are clamped at ≥ 0.
  Values stay floats here; the ``.fap`` writer's caller rounds them.
* FAPU0 are measured on the neutral frame in capture units (:func:`measure_fapu`), so the FAPs
  are the performer's motion in the performer's own proportions.

Head rotation (FAPs 48-50, in AU = 1e-5 rad) is read from ``R0 · R · R0ᵀ`` (the head rotation in
face axes) with ONE composition order, which the server's deformer uses too::

    R = R_yaw(FAP 49) @ R_pitch(FAP 48) @ R_roll(FAP 50)      i.e. v' = Ry · Rx · Rz · v

(roll applied first, then pitch, then yaw; intrinsic Y-X-Z). Positive pitch turns about +x
(the face looks down), positive yaw about +y (towards the face's left), positive roll about +z
(the top of the head towards the face's right), all right-handed.

Inner lip (FAPs 4-13) from outer lip: mocap markers sit on the outer lip contour (8.x); the
inner contour (2.2-2.9) is hidden. When an inner-lip FP is not tracked but its outer-lip
counterpart is, the inner FAP is set equal to the outer one: each pair (4↔51, 5↔52, 6↔53,
7↔54, 8↔55, 9↔56, 10↔57, 11↔58, 12↔59, 13↔60) has the same FAPU, axis and sign, so equal
values mean the inner contour point moves by the same millimetres as the outer one — the lip
is treated as a band of constant thickness. That is exact for lip opening driven by the jaw
and for lip-corner stretch, and ignores lip rolling/pressing (which no outer marker sees).
Without it the deformer would hold the inner lip still as an anchor while the outer lip moves.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from client.errors import TrackingError
from protocol.faps import AU_RADIANS, FAPS, NUM_FAPS, Axis, Fap, Fapu, Motion, fap, fap_index
from protocol.feature_points import FeaturePoint
from protocol.rotations import axis_rotation

Array = NDArray[np.float64]

HEAD_FAPS: tuple[int, int, int] = (48, 49, 50)
"""head_pitch, head_yaw, head_roll."""

INNER_FROM_OUTER: dict[int, int] = {
    4: 51,
    5: 52,
    6: 53,
    7: 54,
    8: 55,
    9: 56,
    10: 57,
    11: 58,
    12: 59,
    13: 60,
}
"""Inner-lip FAP -> the outer-lip FAP it is copied from when its FP is not tracked."""

TRANSLATION_FAPS: tuple[Fap, ...] = tuple(
    f for f in FAPS if f.motion is Motion.TRANSLATION and f.feature_point is not None
)
"""The FAPs a tracked point measures directly (one FP, one axis)."""

_FP = FeaturePoint.parse


# ---------------------------------------------------------------------------------------------
# Head rotation <-> FAPs 48-50


def _signed(number: int) -> tuple[Axis, int]:
    f = fap(number)
    assert f.axis is not None
    return f.axis, f.sign


def head_rotation(pitch: float, yaw: float, roll: float) -> Array:
    """Face-axes rotation (3, 3) for head angles in radians: ``Ry(yaw) @ Rx(pitch) @ Rz(roll)``.

    Axis and sign of each angle come from :data:`protocol.faps.FAPS` (48 pitch about +x, 49 yaw
    about +y, 50 roll about +z, positive = right-handed).
    """
    (ax_p, s_p), (ax_y, s_y), (ax_r, s_r) = (_signed(n) for n in HEAD_FAPS)
    return (
        axis_rotation(int(ax_y), s_y * yaw)
        @ axis_rotation(int(ax_p), s_p * pitch)
        @ axis_rotation(int(ax_r), s_r * roll)
    )


def head_angles(rotation: Array) -> tuple[float, float, float]:
    """(pitch, yaw, roll) in radians with ``rotation == head_rotation(pitch, yaw, roll)``.

    For ``Ry(a) Rx(b) Rz(c)``: ``R[1,2] = −sin b``, ``R[0,2]/R[2,2] = tan a`` and
    ``R[1,0]/R[1,1] = tan c``. Pitch is kept in [−90°, 90°]; at exactly ±90° (gimbal lock, far
    outside any head's range) the split between yaw and roll is arbitrary.
    """
    r = np.asarray(rotation, dtype=np.float64)
    pitch = math.asin(max(-1.0, min(1.0, -float(r[1, 2]))))
    yaw = math.atan2(float(r[0, 2]), float(r[2, 2]))
    roll = math.atan2(float(r[1, 0]), float(r[1, 1]))
    (_, s_p), (_, s_y), (_, s_r) = (_signed(n) for n in HEAD_FAPS)
    return s_p * pitch, s_y * yaw, s_r * roll


def head_faps(rotation: Array) -> dict[int, float]:
    """FAPs 48-50 in AU for a face-axes head rotation (3, 3)."""
    return {
        n: angle / AU_RADIANS for n, angle in zip(HEAD_FAPS, head_angles(rotation), strict=True)
    }


# ---------------------------------------------------------------------------------------------
# Eyeball rotation <-> FAPs 23-26

GAZE_FAPS: tuple[int, int, int, int] = (23, 24, 25, 26)
"""yaw_l_eyeball, yaw_r_eyeball, pitch_l_eyeball, pitch_r_eyeball."""

EYE_RADIUS_PER_WIDTH = 0.35
"""Radius on which the iris centre turns, as a fraction of the eye's corner-to-corner width.

The eyeball turns about a centre ~13.5 mm behind the corneal apex and the iris lies ~3.5 mm
behind the apex, so the iris centre moves on a ~10 mm radius; the adult palpebral fissure
(3.7 to 3.11) is 28-30 mm wide. An error in this ratio scales the gaze angles, not their sign.
"""

EYE_CLOSED_FRACTION = 0.4
"""An eye whose lid gap is below this fraction of the neutral gap counts as closed: the tracker
then guesses the iris under the lid, so that eye's FAPs 23-26 hold their last value."""


@dataclass(frozen=True, slots=True)
class EyeFps:
    """The feature points one eye's gaze is measured from, and its FAPs."""

    yaw_fap: int
    pitch_fap: int
    pupil: FeaturePoint
    corners: tuple[FeaturePoint, FeaturePoint]
    lids: tuple[FeaturePoint, FeaturePoint]  # upper, lower


EYES: tuple[EyeFps, EyeFps] = (
    EyeFps(23, 25, _FP("3.5"), (_FP("3.7"), _FP("3.11")), (_FP("3.1"), _FP("3.3"))),
    EyeFps(24, 26, _FP("3.6"), (_FP("3.12"), _FP("3.8")), (_FP("3.2"), _FP("3.4"))),
)
"""Left eye, right eye."""


def gaze_direction(yaw: float, pitch: float, eye: EyeFps = EYES[0]) -> Array:
    """(3,) unit gaze in face axes for eyeball angles in radians: ``Ry(yaw) @ Rx(pitch) @ +z``.

    Axis and sign come from :data:`protocol.faps.FAPS` (yaw about +y, positive towards the
    face's own left for BOTH eyes; pitch about +x, positive looking down). Pitch is applied
    first, as for the head (FAPs 48-50).
    """
    (ax_y, s_y), (ax_p, s_p) = _signed(eye.yaw_fap), _signed(eye.pitch_fap)
    rotation = axis_rotation(int(ax_y), s_y * yaw) @ axis_rotation(int(ax_p), s_p * pitch)
    return np.asarray(rotation @ np.array([0.0, 0.0, 1.0]), dtype=np.float64)


def gaze_angles(direction: Array, eye: EyeFps = EYES[0]) -> tuple[float, float]:
    """(yaw, pitch) in radians with ``gaze_direction(yaw, pitch) ∥ direction`` (z > 0 assumed).

    ``Ry(a) Rx(b) ẑ = (sin a cos b, −sin b, cos a cos b)``.
    """
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    (_, s_y), (_, s_p) = _signed(eye.yaw_fap), _signed(eye.pitch_fap)
    yaw = math.atan2(float(d[0]), float(d[2]))
    pitch = math.asin(max(-1.0, min(1.0, -float(d[1]))))
    return s_y * yaw, s_p * pitch


def gaze_from_offset(offset: Array, eye: EyeFps = EYES[0]) -> tuple[float, float]:
    """(yaw, pitch) in radians from the iris's (x, y) shift in face axes, in eyeball radii.

    The iris centre sits on a sphere about the eyeball centre, so an in-plane shift ``(x, y)``
    is the gaze's (x, y) and ``z = √(1 − x² − y²)``; a shift beyond one radius (a mistracked
    iris) is clipped to the sphere's rim.
    """
    xy = np.asarray(offset, dtype=np.float64)[:2]
    r = float(np.linalg.norm(xy))
    if r > 1.0:
        xy = xy / r
        r = 1.0
    return gaze_angles(np.array([xy[0], xy[1], math.sqrt(max(0.0, 1.0 - r * r))]), eye)


@dataclass(frozen=True, slots=True)
class _EyePlan:
    spec: EyeFps
    yaw_idx: int
    pitch_idx: int
    pupil: int  # rows of the points arrays
    corners: tuple[int, int]
    lids: tuple[int, int] | None
    offset0: Array  # (2,) neutral iris (x, y) relative to the corners' midpoint
    radius: float  # capture units
    gap0: float  # neutral lid gap (capture units), when ``lids``


# ---------------------------------------------------------------------------------------------
# Face axes and FAPU of the neutral frame


def _present(points: Mapping[FeaturePoint, Array], label: str) -> Array | None:
    p = points.get(_FP(label))
    if p is None:
        return None
    arr = np.asarray(p, dtype=np.float64)
    return arr if bool(np.all(np.isfinite(arr))) else None


def face_axes(neutral: Mapping[FeaturePoint, Array], up: Array | None = None) -> Array:
    """``R0`` (3, 3): rows are the face's +x (left), +y (up), +z (out) in capture coordinates.

    ``R0 @ p`` expresses a captured point in face axes. +x is the mean left-minus-right
    vector over every mirrored FP pair present (the labels fix which side is left). +y is
    ``up`` — a capture-space direction the caller knows to be up (camera trackers: the image's
    up; a C3D map's ``"up"``) — made orthogonal to +x. Without it, "up" is the mean of the
    eye/brow/forehead points (groups 3, 4, 11) minus the mean of the mouth/chin points (groups
    2, 8); that line leans back with the face's profile (the mouth is in front of the eyes), so
    the face axes then come out pitched by that lean (typically 10-15°) and the head-pitch
    FAP's axis with them. +z = x × y completes the right-handed frame and points out of the
    face.
    """
    lr = np.zeros(3)
    pairs = 0
    upper: list[Array] = []
    lower: list[Array] = []
    for fp_, raw in neutral.items():
        p = np.asarray(raw, dtype=np.float64)
        if not bool(np.all(np.isfinite(p))):
            continue
        if fp_.side > 0:
            q = neutral.get(fp_.mirror)
            if q is not None and bool(np.all(np.isfinite(q))):
                lr += p - np.asarray(q, dtype=np.float64)
                pairs += 1
        if fp_.group in (3, 4, 11):
            upper.append(p)
        elif fp_.group in (2, 8):
            lower.append(p)
    if pairs == 0 or float(np.linalg.norm(lr)) == 0.0:
        raise TrackingError(
            "cannot find the face's left-right axis on the neutral frame: track at least one "
            "mirrored feature-point pair (e.g. lip corners 8.3/8.4 or eye corners 3.7/3.12)"
        )
    x = lr / np.linalg.norm(lr)
    if up is None:
        if not upper or not lower:
            raise TrackingError(
                "cannot find the face's up axis on the neutral frame: track at least one eye "
                "or brow point (groups 3, 4) and one mouth or chin point (groups 2, 8), or "
                'give the capture\'s up direction (marker map key "up", e.g. "+z")'
            )
        up = np.mean(upper, axis=0) - np.mean(lower, axis=0)
    up = np.asarray(up, dtype=np.float64)
    y = up - (up @ x) * x
    if not float(np.linalg.norm(y)) > 1e-6 * float(np.linalg.norm(up)):
        raise TrackingError(
            "the up direction is parallel to the face's left-right axis on the neutral frame "
            '(is the map\'s "up" right, or is the face lying on its side?)'
        )
    y /= np.linalg.norm(y)
    return np.stack([x, y, np.cross(x, y)])


@dataclass(frozen=True, slots=True)
class FapuMeasurement:
    """FAPU0 of the neutral frame (capture units; one FAPU = value / 1024) and how they were got.

    Attributes:
        fapu0: distance FAPU0 per :class:`Fapu` that could be measured (> 0).
        notes: substitutes used or units that could not be measured, for the summary.
    """

    fapu0: dict[Fapu, float]
    notes: tuple[str, ...] = ()


def _eye_centre(
    points: Mapping[FeaturePoint, Array], pupil: str, corners: tuple[str, str]
) -> tuple[Array | None, bool]:
    p = _present(points, pupil)
    if p is not None:
        return p, False
    a, b = (_present(points, c) for c in corners)
    if a is None or b is None:
        return None, False
    return (a + b) / 2.0, True


def measure_fapu(neutral: Mapping[FeaturePoint, Array]) -> FapuMeasurement:
    """FAPU0 from neutral feature points (face axes) as docs/ALGORITHM.md §10.2 defines them.

    IRISD0 = 3.1.y − 3.3.y (averaged with 3.2.y − 3.4.y when both eyes are there);
    ES0 = 3.5.x − 3.6.x; ENS0 = pupil height (mean of both) − 9.15.y; MNS0 = 9.15.y − 2.2.y;
    MW0 = 8.3.x − 8.4.x. Substitutes, each reported in ``notes``: pupils → midpoints of the
    eye corners (3.7/3.11, 3.8/3.12); 2.2 → midpoint of 8.1 and 8.2 (the lip line of a closed
    neutral mouth); 8.3/8.4 → 2.4/2.5.
    """
    out: dict[Fapu, float] = {}
    notes: list[str] = []

    lids = []
    for upper_lid, lower_lid in (("3.1", "3.3"), ("3.2", "3.4")):
        a, b = _present(neutral, upper_lid), _present(neutral, lower_lid)
        if a is not None and b is not None:
            lids.append(float(a[1] - b[1]))
    if lids:
        out[Fapu.IRISD] = float(np.mean(lids))

    left, left_sub = _eye_centre(neutral, "3.5", ("3.7", "3.11"))
    right, right_sub = _eye_centre(neutral, "3.6", ("3.8", "3.12"))
    if left_sub or right_sub:
        notes.append("pupils 3.5/3.6 not tracked: eye centres taken between the eye corners")
    if left is not None and right is not None:
        out[Fapu.ES] = float(left[0] - right[0])
    nose = _present(neutral, "9.15")
    eyes = [e for e in (left, right) if e is not None]
    if nose is not None and eyes:
        out[Fapu.ENS] = float(np.mean([e[1] for e in eyes]) - nose[1])

    lip = _present(neutral, "2.2")
    if lip is None:
        top, bottom = _present(neutral, "8.1"), _present(neutral, "8.2")
        if top is not None and bottom is not None:
            lip = (top + bottom) / 2.0
            notes.append("2.2 not tracked: MNS0 measured to the midpoint of 8.1 and 8.2")
    if nose is not None and lip is not None:
        out[Fapu.MNS] = float(nose[1] - lip[1])

    lc, rc = _present(neutral, "8.3"), _present(neutral, "8.4")
    if lc is None or rc is None:
        lc, rc = _present(neutral, "2.4"), _present(neutral, "2.5")
        if lc is not None and rc is not None:
            notes.append("8.3/8.4 not tracked: MW0 measured between 2.4 and 2.5")
    if lc is not None and rc is not None:
        out[Fapu.MW] = float(lc[0] - rc[0])

    for unit in (Fapu.IRISD, Fapu.ES, Fapu.ENS, Fapu.MNS, Fapu.MW):
        value = out.get(unit)
        if value is None:
            notes.append(f"{unit.value}0 cannot be measured: its FAPs are not produced")
        elif not value > 0.0:
            notes.append(
                f"{unit.value}0 = {value:.4g} on the neutral frame is not positive (eyes closed, "
                "mouth open, or axes wrong?): its FAPs are not produced"
            )
            del out[unit]
    return FapuMeasurement(out, tuple(notes))


# ---------------------------------------------------------------------------------------------
# FAP <-> FP displacement


def fp_displacements(
    values: Mapping[int, float], fapu0: Mapping[Fapu, float]
) -> dict[FeaturePoint, Array]:
    """The FP displacements (face axes, capture units) that translational FAPs prescribe.

    The inverse of :class:`FapExtractor` for synthesis and tests: FAPs sharing an FP add up
    (they move it along different axes). Rotation FAPs are ignored.
    """
    out: dict[FeaturePoint, Array] = {}
    for number, value in values.items():
        f = fap(number)
        if f.motion is not Motion.TRANSLATION or f.feature_point is None or f.axis is None:
            continue
        d = out.setdefault(f.feature_point, np.zeros(3))
        d[int(f.axis)] += f.sign * value * fapu0[f.fapu] / 1024.0
    return out


@dataclass(frozen=True, slots=True)
class _Plan:
    fap_idx: NDArray[np.intp]
    row: NDArray[np.intp]
    axis: NDArray[np.intp]
    coef: Array  # sign * 1024 / FAPU0


@dataclass(slots=True)
class FapExtractor:
    """Turns compensated FP positions of one frame into FAP values.

    Args:
        labels: the K tracked feature points, in the row order of every points array.
        neutral: (K, 3) compensated neutral positions (face axes), NaN = not tracked.
        fapu0: FAPU0 per unit (:func:`measure_fapu`).
        use_depth: also produce FAPs along z (thrust/push); off for monocular trackers whose
            depth is a model guess.
        derive_inner_lip: copy outer-lip FAPs to untracked inner-lip FAPs (module doc).
        gaze: the pupil FPs 3.5/3.6 are tracked irises (MediaPipe's refined iris landmarks),
            so eyeball FAPs 23-26 are measured from them (module doc). Off for markers and
            for pupils placed between the eye corners, which do not follow the gaze.

    Attributes:
        measured: FAP numbers read directly from an FP.
        gaze_faps: eyeball FAPs (23-26) measured from the irises.
        derived: inner FAP -> outer FAP copied from.
        skipped: FAP number -> why it is not produced (only for FAPs whose FP is tracked or
            that are derivable; the rest of the 66 simply have no point).
    """

    labels: Sequence[FeaturePoint]
    neutral: Array
    fapu0: Mapping[Fapu, float]
    use_depth: bool = True
    derive_inner_lip: bool = True
    gaze: bool = False
    measured: tuple[int, ...] = field(init=False)
    gaze_faps: tuple[int, ...] = field(init=False)
    derived: dict[int, int] = field(init=False)
    skipped: dict[int, str] = field(init=False)
    _plan: _Plan = field(init=False)
    _eyes: tuple[_EyePlan, ...] = field(init=False)
    _unidirectional: NDArray[np.intp] = field(init=False)

    def __post_init__(self) -> None:
        self.neutral = np.asarray(self.neutral, dtype=np.float64)
        if self.neutral.shape != (len(self.labels), 3):
            raise TrackingError(
                f"neutral points {self.neutral.shape} do not match {len(self.labels)} labels"
            )
        row_of = {fp_: i for i, fp_ in enumerate(self.labels)}
        tracked = {fp_ for fp_, i in row_of.items() if bool(np.all(np.isfinite(self.neutral[i])))}
        fap_idx: list[int] = []
        rows: list[int] = []
        axes: list[int] = []
        coefs: list[float] = []
        skipped: dict[int, str] = {}
        for f in TRANSLATION_FAPS:
            assert f.feature_point is not None
            assert f.axis is not None
            if f.feature_point not in tracked:
                continue
            if f.axis is Axis.Z and not self.use_depth:
                skipped[f.number] = f"depth of {f.feature_point} is not measured by this tracker"
                continue
            unit = self.fapu0.get(f.fapu)
            if unit is None or not unit > 0.0:
                skipped[f.number] = f"{f.fapu.value}0 was not measured on the neutral frame"
                continue
            fap_idx.append(f.index)
            rows.append(row_of[f.feature_point])
            axes.append(int(f.axis))
            coefs.append(f.sign * 1024.0 / unit)
        self.measured = tuple(FAPS[i].number for i in fap_idx)
        self.derived = {}
        if self.derive_inner_lip:
            for inner, outer in INNER_FROM_OUTER.items():
                if inner not in self.measured and outer in self.measured:
                    self.derived[inner] = outer
                    skipped.pop(inner, None)
        self._eyes = self._plan_eyes(row_of, tracked, skipped) if self.gaze else ()
        self.gaze_faps = tuple(
            sorted(FAPS[i].number for e in self._eyes for i in (e.yaw_idx, e.pitch_idx))
        )
        self.skipped = skipped
        self._plan = _Plan(
            np.array(fap_idx, dtype=np.intp),
            np.array(rows, dtype=np.intp),
            np.array(axes, dtype=np.intp),
            np.array(coefs, dtype=np.float64),
        )
        self._unidirectional = np.array([f.index for f in FAPS if f.unidirectional], dtype=np.intp)

    def _plan_eyes(
        self,
        row_of: Mapping[FeaturePoint, int],
        tracked: set[FeaturePoint],
        skipped: dict[int, str],
    ) -> tuple[_EyePlan, ...]:
        plans: list[_EyePlan] = []
        for eye in EYES:
            if eye.pupil not in tracked:
                continue
            missing = [str(c) for c in eye.corners if c not in tracked]
            if missing:
                for n in (eye.yaw_fap, eye.pitch_fap):
                    skipped[n] = f"eye corner(s) {', '.join(missing)} not tracked"
                continue
            pupil, a, b = (self.neutral[row_of[fp_], :2] for fp_ in (eye.pupil, *eye.corners))
            width = float(np.linalg.norm(a - b))
            if not width > 0.0:
                for n in (eye.yaw_fap, eye.pitch_fap):
                    skipped[n] = f"eye corners {eye.corners[0]}/{eye.corners[1]} coincide"
                continue
            lids: tuple[int, int] | None = None
            gap0 = math.nan
            if all(fp_ in tracked for fp_ in eye.lids):
                top, bottom = row_of[eye.lids[0]], row_of[eye.lids[1]]
                gap0 = float(self.neutral[top, 1] - self.neutral[bottom, 1])
                lids = (top, bottom) if gap0 > 0.0 else None
            plans.append(
                _EyePlan(
                    spec=eye,
                    yaw_idx=fap_index(eye.yaw_fap),
                    pitch_idx=fap_index(eye.pitch_fap),
                    pupil=row_of[eye.pupil],
                    corners=(row_of[eye.corners[0]], row_of[eye.corners[1]]),
                    lids=lids,
                    offset0=pupil - (a + b) / 2.0,
                    radius=EYE_RADIUS_PER_WIDTH * width,
                    gap0=gap0,
                )
            )
        return tuple(plans)

    @property
    def rows_used(self) -> tuple[int, ...]:
        """Rows of the points arrays (FPs) that some produced FAP reads."""
        eye_rows = {r for e in self._eyes for r in (e.pupil, *e.corners)}
        return tuple(sorted({int(r) for r in self._plan.row} | eye_rows))

    @property
    def produced(self) -> tuple[int, ...]:
        """Every FAP number this extractor outputs except 48-50 (measured, derived, gaze)."""
        return tuple(sorted((*self.measured, *self.derived, *self.gaze_faps)))

    def extract(
        self, points: Array, head: Array | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """FAP values and mask for one frame.

        Args:
            points: (K, 3) compensated positions (face axes), NaN rows = lost this frame.
            head: (3, 3) head rotation in face axes (``R0 R R0ᵀ``), or None for no head FAPs.

        Returns:
            ``(values (68,) float64, mask (68,) bool)``; FAPs whose FP is lost are unmasked
            (the pipeline holds their last value).
        """
        values = np.zeros(NUM_FAPS)
        mask = np.zeros(NUM_FAPS, dtype=np.bool_)
        plan = self._plan
        delta = (
            np.asarray(points, dtype=np.float64)[plan.row, plan.axis]
            - self.neutral[plan.row, plan.axis]
        )
        ok = np.isfinite(delta)
        values[plan.fap_idx[ok]] = plan.coef[ok] * delta[ok]
        mask[plan.fap_idx[ok]] = True
        for inner, outer in self.derived.items():
            o = fap_index(outer)
            if mask[o]:
                values[fap_index(inner)] = values[o]
                mask[fap_index(inner)] = True
        uni = self._unidirectional
        values[uni] = np.maximum(values[uni], 0.0)
        pts = np.asarray(points, dtype=np.float64)
        for eye in self._eyes:
            angles = self._eye_angles(eye, pts)
            if angles is not None:
                values[[eye.yaw_idx, eye.pitch_idx]] = np.array(angles) / AU_RADIANS
                mask[[eye.yaw_idx, eye.pitch_idx]] = True
        if head is not None:
            for number, value in head_faps(head).items():
                values[fap_index(number)] = value
                mask[fap_index(number)] = True
        return values, mask

    @staticmethod
    def _eye_angles(eye: _EyePlan, points: Array) -> tuple[float, float] | None:
        """(yaw, pitch) rad of one eye, or None while it is lost or closed (FAPs held)."""
        pupil, a, b = points[eye.pupil, :2], points[eye.corners[0], :2], points[eye.corners[1], :2]
        if not bool(np.all(np.isfinite(pupil)) and np.all(np.isfinite(a + b))):
            return None
        if eye.lids is not None:
            gap = float(points[eye.lids[0], 1] - points[eye.lids[1], 1])
            if math.isfinite(gap) and gap < EYE_CLOSED_FRACTION * eye.gap0:
                return None
        offset = pupil - (a + b) / 2.0 - eye.offset0
        return gaze_from_offset(offset / eye.radius, eye.spec)
