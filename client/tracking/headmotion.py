"""Rigid head motion between a neutral frame and the current frame (docs/TRACKING.md §2).

A pose maps neutral head points to the current frame: ``p' = s · R · p + t`` (``s = 1`` for
calibrated 3-D markers; image-space landmark trackers fit ``s`` too, because the face's image
grows as it comes closer to the camera).

Two estimators are offered:

* ``"kabsch"`` (default): the least-squares rotation of the centred point sets (Kabsch/Horn;
  with scale, Umeyama). It uses every marker and is the optimum under isotropic noise.
* ``"linear"``: the paper's translation-invariant method (docs/TRACKING.md §2.3). Differences
  of marker pairs cancel ``t``; with three markers ``n1 = unit(p2 − p1)``, ``n2 = unit(p3 − p1)``
  and the pseudo-correspondence ``n3 = unit(n1 × n2)`` give
  ``R = [n1' n2' n3'] [n1 n2 n3]⁻¹``. With noise that matrix is not orthonormal, so it is
  projected onto SO(3) (the polar factor, by SVD, with the determinant forced to +1). ``t`` then
  comes from the centroids of all markers, which is less noisy than substituting one marker.

Degenerate frames are refused with :class:`DegenerateFrame` rather than producing a wild
rotation: fewer than three usable markers, or markers (nearly) on one line: ``|n1 × n2| <
sin 5°`` for the linear method, and its many-marker analogue (second / first singular value of
the centred points below ``sin 5°``) for Kabsch. The caller holds the last good pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from client.errors import TrackingError

Method = Literal["kabsch", "linear"]
METHODS: tuple[Method, ...] = ("kabsch", "linear")

MIN_SIN = math.sin(math.radians(5.0))
"""Markers whose spanning directions are closer than 5° to parallel do not fix a rotation."""

MIN_MARKERS = 3

Array = NDArray[np.float64]


class DegenerateFrame(TrackingError):
    """This frame's head markers cannot determine a rotation (too few, or collinear)."""


@dataclass(frozen=True, slots=True)
class RigidPose:
    """``p' = scale · rotation @ p + translation`` from the neutral frame to the current one.

    Attributes:
        rotation: (3, 3) float64, proper rotation (det +1), capture axes.
        translation: (3,) float64, capture units.
        scale: similarity scale (1 for metric 3-D markers).
    """

    rotation: Array
    translation: Array
    scale: float = 1.0

    @classmethod
    def identity(cls) -> RigidPose:
        return cls(np.eye(3), np.zeros(3), 1.0)

    def apply(self, points: Array) -> Array:
        """Neutral-frame points (N, 3) -> current-frame points (N, 3)."""
        return np.asarray(self.scale * (points @ self.rotation.T) + self.translation)

    def undo(self, points: Array) -> Array:
        """Current-frame points (N, 3) -> the neutral frame's head pose: ``Rᵀ (p' − t) / s``."""
        return np.asarray(((points - self.translation) @ self.rotation) / self.scale)


def project_to_rotation(matrix: Array) -> Array:
    """The proper rotation nearest to ``matrix`` (3, 3) in the Frobenius norm (polar factor).

    The SVD's determinant correction flips the least significant singular direction, so a
    reflection never comes out even when noise makes ``det(matrix) < 0``.
    """
    u, _, vt = np.linalg.svd(matrix)
    d = 1.0 if np.linalg.det(u @ vt) >= 0.0 else -1.0
    return np.asarray(u @ np.diag([1.0, 1.0, d]) @ vt)


def _check_pair(neutral: Array, current: Array) -> tuple[Array, Array]:
    a = np.asarray(neutral, dtype=np.float64)
    b = np.asarray(current, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape != b.shape:
        raise TrackingError(
            f"head points must be two (N, 3) arrays of the same shape, got {a.shape} and {b.shape}"
        )
    if a.shape[0] < MIN_MARKERS:
        raise DegenerateFrame(f"only {a.shape[0]} head markers (at least {MIN_MARKERS} needed)")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise DegenerateFrame("head markers contain NaN/inf: drop missing markers before fitting")
    return a, b


def spread_sine(points: Array) -> float:
    """How far (N, 3) points are from a line: second / first singular value of the centred set.

    For three markers this behaves like the sine of the triangle's smallest spanning angle;
    below :data:`MIN_SIN` the rotation about that line is not determined.
    """
    centred = points - points.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    return float(s[1] / s[0]) if s[0] > 0.0 else 0.0


def fit_kabsch(neutral: Array, current: Array, *, with_scale: bool = False) -> RigidPose:
    """Least-squares pose mapping ``neutral`` (N, 3) onto ``current`` (N, 3), N ≥ 3.

    Raises :class:`DegenerateFrame` when either set is (nearly) collinear.
    """
    a, b = _check_pair(neutral, current)
    for name, pts in (("neutral", a), ("current", b)):
        if spread_sine(pts) < MIN_SIN:
            raise DegenerateFrame(f"{name} head markers are (nearly) collinear")
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    a0, b0 = a - ca, b - cb
    u, s, vt = np.linalg.svd(a0.T @ b0)
    d = 1.0 if np.linalg.det(vt.T @ u.T) >= 0.0 else -1.0
    signs = np.array([1.0, 1.0, d])
    rotation = vt.T @ np.diag(signs) @ u.T
    scale = float((s * signs).sum() / (a0 * a0).sum()) if with_scale else 1.0
    return RigidPose(rotation, cb - scale * rotation @ ca, scale)


def _frame(p1: Array, p2: Array, p3: Array, name: str) -> Array:
    """Columns ``[n1 n2 n3]`` of the translation-invariant method; checks the 5° limit."""
    n1 = (p2 - p1) / np.linalg.norm(p2 - p1)
    n2 = (p3 - p1) / np.linalg.norm(p3 - p1)
    cross = np.cross(n1, n2)
    norm = float(np.linalg.norm(cross))
    if not norm >= MIN_SIN:  # also catches NaN from coincident markers
        raise DegenerateFrame(
            f"{name} head markers are (nearly) collinear: |n1 x n2| = {norm:.4f} < sin 5°"
        )
    return np.column_stack([n1, n2, cross / norm])


def fit_linear(
    neutral: Array,
    current: Array,
    *,
    with_scale: bool = False,
    triple: tuple[int, int, int] = (0, 1, 2),
) -> RigidPose:
    """The paper's linear, translation-invariant pose from the markers ``triple`` of (N, 3) sets.

    ``R = project([n1' n2' n3'] [n1 n2 n3]⁻¹)``; ``t`` and (optionally) the scale use all N
    markers' centroids and RMS radii.
    """
    a, b = _check_pair(neutral, current)
    i, j, k = triple
    frame_a = _frame(a[i], a[j], a[k], "neutral")
    frame_b = _frame(b[i], b[j], b[k], "current")
    rotation = project_to_rotation(frame_b @ np.linalg.inv(frame_a))
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    scale = 1.0
    if with_scale:
        scale = float(np.sqrt(((b - cb) ** 2).sum() / ((a - ca) ** 2).sum()))
    return RigidPose(rotation, cb - scale * rotation @ ca, scale)


def well_spread_triple(points: Array) -> tuple[int, int, int]:
    """Three indices of (N, 3) points spanning a large triangle (greedy, deterministic).

    The linear method only sees three markers, so it should see the three that pin the
    rotation best: the point farthest from the centroid, the point farthest from it, and the
    point farthest from the line through both.
    """
    c = points.mean(axis=0)
    i = int(np.argmax(np.linalg.norm(points - c, axis=1)))
    j = int(np.argmax(np.linalg.norm(points - points[i], axis=1)))
    axis = points[j] - points[i]
    axis = axis / (np.linalg.norm(axis) or 1.0)
    rel = points - points[i]
    off_line = np.linalg.norm(rel - np.outer(rel @ axis, axis), axis=1)
    k = int(np.argmax(off_line))
    return (i, j, k)


class HeadTracker:
    """Poses of successive frames relative to a fixed neutral set of head points.

    Args:
        neutral: (H, 3) head points of the neutral frame (NaN rows = marker absent).
        method: ``"kabsch"`` or ``"linear"``.
        with_scale: fit a similarity scale (image-space landmarks).

    :meth:`solve` uses the markers present in both frames and raises :class:`DegenerateFrame`
    when they cannot fix a pose.
    """

    def __init__(self, neutral: Array, *, method: Method = "kabsch", with_scale: bool = False):
        if method not in METHODS:
            raise TrackingError(f"unknown head-motion method {method!r}: use one of {METHODS}")
        self.neutral = np.asarray(neutral, dtype=np.float64)
        self.method: Method = method
        self.with_scale = with_scale
        present = np.all(np.isfinite(self.neutral), axis=1)
        if present.sum() < MIN_MARKERS:
            raise TrackingError(
                f"the neutral frame has {int(present.sum())} usable head markers; "
                f"at least {MIN_MARKERS} non-collinear ones are needed (pick another --neutral)"
            )
        # The triple choice depends only on which markers are visible, so it is cached per mask.
        self._triples: dict[bytes, tuple[int, int, int]] = {}

    def solve(self, current: Array) -> RigidPose:
        """The pose of ``current`` (H, 3) (NaN rows = absent) relative to the neutral frame."""
        cur = np.asarray(current, dtype=np.float64)
        if cur.shape != self.neutral.shape:
            raise TrackingError(
                f"frame has {cur.shape} head points, the neutral frame {self.neutral.shape}"
            )
        both = np.all(np.isfinite(cur), axis=1) & np.all(np.isfinite(self.neutral), axis=1)
        count = int(both.sum())
        if count < MIN_MARKERS:
            raise DegenerateFrame(f"only {count} head markers visible ({MIN_MARKERS} needed)")
        a, b = self.neutral[both], cur[both]
        if self.method == "kabsch":
            return fit_kabsch(a, b, with_scale=self.with_scale)
        key = both.tobytes()
        triple = self._triples.get(key)
        if triple is None:
            triple = self._triples[key] = well_spread_triple(a)
        return fit_linear(a, b, with_scale=self.with_scale, triple=triple)
