"""Track -> FAP frames: neutral frame, head motion, compensation, FAPs, holding lost data.

Per frame ``f`` (docs/TRACKING.md §2-§7):

1. pose ``(s, R, t)`` of the head points relative to the neutral frame
   (:class:`~client.tracking.headmotion.HeadTracker`);
2. compensation ``p̃ = R0 · Rᵀ (p' − t) / s`` into face axes;
3. FAPs from ``p̃ − p̃(f0)`` (:class:`~client.tracking.faps_from_points.FapExtractor`), eyeball
   FAPs 23-26 from the irises when the track has them (``Track.gaze``), and head FAPs 48-50
   from ``R0 R R0ᵀ``.

Nothing in a track makes this crash: a frame with no face at all repeats the previous frame's
FAPs; a frame whose head markers cannot fix a pose (< 3 visible, collinear) keeps the last pose;
a lost feature point keeps its FAPs' last values. Every such frame is listed in the
:class:`TrackSummary`. Every output frame carries the same mask (the FAPs this take can
produce), so a ``.fap`` file or a live stream never flickers FAPs on and off.

Neutral frame: ``neutral=N`` uses frame N. Otherwise (auto) the frame whose mouth is most
closed and, among those within 1 % of the face size of that minimum, whose eyes are the most
open: mouth = distance 2.2–2.3 (else 8.1–8.2), eyes = mean of 3.1–3.3 and 3.2–3.4, both
divided by the RMS radius of the head points so that moving towards the camera does not
matter (distances in the image plane for trackers whose depth is a model guess), and both
median-filtered over 5 frames so that one mistracked frame is never chosen. Without those
points it falls back to the first frame with a complete head.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from client.errors import TrackingError
from client.tracking.faps_from_points import HEAD_FAPS, FapExtractor, face_axes, measure_fapu
from client.tracking.headmotion import DegenerateFrame, HeadTracker, Method, RigidPose
from client.tracking.sources import Track
from protocol.faps import FAPS, NUM_FAPS, Fapu, fap_index
from protocol.feature_points import FeaturePoint
from protocol.frame import FapFrame

Array = NDArray[np.float64]
Progress = Callable[[int, int], None]
"""``progress(done, total)`` called every few frames and at the end."""

NEUTRAL_MOUTH_TOLERANCE = 0.01
"""Mouth gaps within this fraction of the head radius of the smallest count as closed."""

NEUTRAL_SMOOTHING = 5
"""Frames of the running median applied to the mouth and eye measures before choosing."""


@dataclass(slots=True)
class TrackSummary:
    """What a tracking run did, for the user and for tests.

    Attributes:
        kind, source: the track's reader and file.
        frames: frames in and out (always equal).
        fps: the track's frame rate.
        method: head-motion estimator.
        neutral: frame index used as neutral; ``neutral_reason`` says how it was chosen.
        fapu0: FAPU0 measured on the neutral frame (capture units); ``units`` names them.
        produced: FAP numbers in every output frame's mask.
        derived: inner-lip FAP -> outer-lip FAP copied from.
        skipped: FAP -> why it is not produced although its FP is tracked.
        no_face: frames with no tracked point (previous FAPs repeated).
        head_held: frame -> why its head pose was held.
        points_held: FP -> number of frames it was lost while the face was tracked.
        head_rms: median RMS residual of the head fit over fitted frames (capture units),
            a measure of how rigid the chosen head points really were.
        out_of_range: FAP -> frames whose value left the FAP's standard I-frame range.
        notes: reader and FAPU remarks.
    """

    kind: str
    source: str
    frames: int
    fps: float
    method: str
    neutral: int
    neutral_reason: str
    fapu0: dict[Fapu, float]
    units: str
    produced: tuple[int, ...]
    derived: dict[int, int]
    skipped: dict[int, str]
    no_face: list[int] = field(default_factory=list)
    head_held: dict[int, str] = field(default_factory=dict)
    points_held: dict[FeaturePoint, int] = field(default_factory=dict)
    head_rms: float = math.nan
    out_of_range: dict[int, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def lines(self) -> list[str]:
        """Human-readable report lines."""
        fapu = ", ".join(f"{u.value}0={v:.4g}" for u, v in self.fapu0.items())
        out = [
            f"{self.kind} track {self.source}: {self.frames} frames at {self.fps:g} fps",
            f"neutral frame {self.neutral} ({self.neutral_reason}); head motion: {self.method}",
            f"FAPU0 [{self.units}]: {fapu}",
            f"FAPs produced ({len(self.produced)}): {_ranges(self.produced)}",
            f"head-fit residual (median RMS): {self.head_rms:.3g} {self.units}",
        ]
        if self.derived:
            pairs = ", ".join(f"{i}<-{o}" for i, o in sorted(self.derived.items()))
            out.append(f"inner lip derived from outer lip: {pairs}")
        for n, why in sorted(self.skipped.items()):
            out.append(f"FAP {n} not produced: {why}")
        if self.no_face:
            out.append(
                f"{len(self.no_face)} frames without a face held the previous FAPs: "
                f"{_ranges(tuple(self.no_face))}"
            )
        if self.head_held:
            out.append(
                f"{len(self.head_held)} frames held the last head pose: "
                f"{_ranges(tuple(self.head_held))}"
            )
            reasons = sorted(set(self.head_held.values()))
            out.extend(f"  reason: {r}" for r in reasons[:5])
        for fp, count in sorted(self.points_held.items()):
            out.append(f"FP {fp} lost in {count} frames (its FAPs held)")
        for n, count in sorted(self.out_of_range.items()):
            out.append(f"FAP {n} outside its standard range in {count} frames")
        out.extend(self.notes)
        return out


def _ranges(numbers: tuple[int, ...]) -> str:
    """``(1, 2, 3, 7)`` -> ``"1-3, 7"``."""
    if not numbers:
        return "none"
    nums = sorted(numbers)
    parts: list[str] = []
    start = prev = nums[0]
    for n in [*nums[1:], None]:
        if n is not None and n == prev + 1:
            prev = n
            continue
        parts.append(f"{start}" if start == prev else f"{start}-{prev}")
        if n is not None:
            start = prev = n
    return ", ".join(parts)


@dataclass(slots=True)
class TrackResult:
    """FAP frames (values in FAP units, floats; timestamps = capture times) and the summary."""

    frames: list[FapFrame]
    summary: TrackSummary


def _distance(track: Track, a: str, b: str) -> Array | None:
    """Per-frame distance of two FPs; in the image plane when the tracker's depth is a guess."""
    rows = {fp: i for i, fp in enumerate(track.labels)}
    ia, ib = rows.get(FeaturePoint.parse(a)), rows.get(FeaturePoint.parse(b))
    if ia is None or ib is None:
        return None
    axes = slice(None) if track.use_depth else slice(0, 2)
    diff = track.points[:, ia, axes] - track.points[:, ib, axes]
    return np.asarray(np.linalg.norm(diff, axis=1))


def _head_radius(track: Track) -> Array:
    head = track.head if track.use_depth else track.head[:, :, :2]
    complete = np.all(np.isfinite(head), axis=(1, 2))
    radius = np.full(head.shape[0], np.nan)
    full = head[complete]
    centred = full - full.mean(axis=1, keepdims=True)
    radius[complete] = np.sqrt(np.mean(np.sum(centred**2, axis=2), axis=1))
    return radius


def _running_median(x: Array, width: int) -> Array:
    """Centred running median over ``width`` frames, ignoring NaN (NaN if a window has none)."""
    half = width // 2
    windows = np.lib.stride_tricks.sliding_window_view(
        np.pad(x, half, constant_values=np.nan), width
    )
    out = np.full(x.shape, np.nan)
    ok = np.isfinite(windows).any(axis=1)
    out[ok] = np.nanmedian(windows[ok], axis=1)
    return out


def _measure(
    track: Track, pairs: tuple[tuple[str, str], ...], usable: NDArray[np.bool_]
) -> Array | None:
    """Mean FP-pair distance / head radius, median-smoothed; None if never measurable."""
    found = [d for d in (_distance(track, a, b) for a, b in pairs) if d is not None]
    if not found:
        return None
    raw = np.mean(found, axis=0) / _head_radius(track)
    raw[~usable] = np.nan
    if not np.isfinite(raw).any():
        return None
    smooth = _running_median(raw, NEUTRAL_SMOOTHING)
    smooth[~np.isfinite(raw)] = np.nan  # the neutral frame itself must be fully tracked
    return smooth


def choose_neutral(track: Track) -> tuple[int, str]:
    """The auto-picked neutral frame and why (module doc).

    The measures are median-filtered over :data:`NEUTRAL_SMOOTHING` frames first: taking the
    maximum eye opening of raw per-frame values would favour a single mistracked frame (the
    first frame of the py-feat MediaPipe clip is one), and that error would then sit in every
    FAP of the take.
    """
    radius = _head_radius(track)
    usable = np.isfinite(radius) & (radius > 0)
    if not usable.any():
        raise TrackingError(
            f"{track.source}: no frame shows all {track.head.shape[1]} head points; "
            "pass --neutral N for a frame where the face is fully tracked"
        )
    mouth, mouth_name = _measure(track, (("2.2", "2.3"),), usable), "2.2-2.3"
    if mouth is None:
        mouth, mouth_name = _measure(track, (("8.1", "8.2"),), usable), "8.1-8.2"
    eyes = _measure(track, (("3.1", "3.3"), ("3.2", "3.4")), usable)
    candidates = usable.copy()
    reason: list[str] = []
    if mouth is not None:
        candidates &= np.isfinite(mouth)
        closed = float(np.min(mouth[candidates]))
        candidates &= mouth <= closed + NEUTRAL_MOUTH_TOLERANCE
        reason.append(f"mouth {mouth_name} most closed")
    if eyes is not None and np.isfinite(eyes[candidates]).any():
        candidates &= np.isfinite(eyes)
        reason.append("eyes most open")
        return int(np.argmax(np.where(candidates, eyes, -np.inf))), "auto: " + ", ".join(reason)
    if mouth is not None:
        return int(np.argmin(np.where(candidates, mouth, np.inf))), "auto: " + ", ".join(reason)
    first = int(np.flatnonzero(usable)[0])
    return first, "auto: first frame with a complete head (no lip or eyelid points)"


def _fit_rms(pose: RigidPose, neutral: Array, current: Array) -> float:
    ok = np.all(np.isfinite(neutral), axis=1) & np.all(np.isfinite(current), axis=1)
    if not ok.any():
        return math.nan
    r = pose.apply(neutral[ok]) - current[ok]
    return float(np.sqrt(np.mean(np.sum(r * r, axis=1))))


@dataclass(slots=True)
class _Setup:
    """What a track's neutral frame fixes for every later frame."""

    tracker: HeadTracker
    head_neutral: Array
    r0: Array
    """Face axes of the neutral frame: capture → face coordinates."""
    extractor: FapExtractor
    expected: NDArray[np.bool_]
    """(68,) the FAPs every output frame carries."""
    ranges: Array
    """(68, 2) each FAP's standard value range."""


def _neutral(track: Track, neutral: int | None) -> tuple[int, str]:
    """The neutral frame's index and how it was chosen."""
    if neutral is None:
        return choose_neutral(track)
    if not 0 <= neutral < len(track):
        raise TrackingError(
            f"--neutral {neutral} is outside the track's frames 0..{len(track) - 1}"
        )
    return neutral, "given"


def _setup(track: Track, neutral: int, method: Method) -> tuple[_Setup, TrackSummary]:
    """The head tracker, face axes and FAP extractor of ``neutral``, and the run's summary."""
    head_neutral = track.head[neutral]
    tracker = HeadTracker(head_neutral, method=method, with_scale=track.with_scale)
    neutral_points = track.points[neutral]
    present = {
        fp: neutral_points[i]
        for i, fp in enumerate(track.labels)
        if bool(np.all(np.isfinite(neutral_points[i])))
    }
    r0 = face_axes(present, track.up)
    neutral_face = neutral_points @ r0.T
    fapu = measure_fapu({fp: neutral_face[i] for i, fp in enumerate(track.labels)})
    extractor = FapExtractor(
        track.labels, neutral_face, fapu.fapu0, use_depth=track.use_depth, gaze=track.gaze
    )
    if not extractor.produced:
        raise TrackingError(
            f"{track.source}: no FAP can be measured from the tracked points "
            f"({', '.join(map(str, track.labels))}); " + "; ".join(fapu.notes)
        )
    expected = np.zeros(NUM_FAPS, dtype=np.bool_)
    for n in (*extractor.produced, *HEAD_FAPS):
        expected[fap_index(n)] = True
    ranges = np.array([FAPS[i].value_range for i in range(NUM_FAPS)], dtype=np.float64)
    summary = TrackSummary(
        kind=track.kind,
        source=track.source,
        frames=len(track),
        fps=track.fps,
        method=method,
        neutral=neutral,
        neutral_reason="",
        fapu0=dict(fapu.fapu0),
        units=track.units,
        produced=tuple(int(i) + 1 for i in np.flatnonzero(expected)),
        derived=dict(extractor.derived),
        skipped=dict(extractor.skipped),
        notes=[*track.notes, *fapu.notes],
    )
    return _Setup(tracker, head_neutral, r0, extractor, expected, ranges), summary


@dataclass(slots=True)
class _Held:
    """What carries over from frame to frame: the last head pose and the last FAP values."""

    pose: RigidPose = field(default_factory=RigidPose.identity)
    values: Array = field(default_factory=lambda: np.zeros(NUM_FAPS))
    residuals: list[float] = field(default_factory=list)


def _frame_values(
    track: Track, f: int, neutral: int, setup: _Setup, held: _Held, summary: TrackSummary
) -> Array:
    """(68,) FAP values of frame ``f``, lost data held from earlier frames (see the module
    doc); what was held is noted in ``summary``."""
    pts, head = track.points[f], track.head[f]
    if not (np.isfinite(pts).any() or np.isfinite(head).any()):
        summary.no_face.append(f)
        return held.values.copy()
    if f == neutral:  # R(f0) = I by definition; a fit would leave 1e-16 residues
        held.pose = RigidPose.identity()
    else:
        try:
            held.pose = setup.tracker.solve(head)
            held.residuals.append(_fit_rms(held.pose, setup.head_neutral, head))
        except DegenerateFrame as exc:
            summary.head_held[f] = str(exc)
    r0 = setup.r0
    comp = held.pose.undo(pts) @ r0.T
    values, mask = setup.extractor.extract(comp, r0 @ held.pose.rotation @ r0.T)
    lost = setup.expected & ~mask
    values[lost] = held.values[lost]
    for row in setup.extractor.rows_used:  # FP losses that matter: rows the extractor reads
        if not bool(np.all(np.isfinite(pts[row]))):
            fp = track.labels[row]
            summary.points_held[fp] = summary.points_held.get(fp, 0) + 1
    return values


def track_faps(
    track: Track,
    *,
    neutral: int | None = None,
    method: Method = "kabsch",
    progress: Progress | None = None,
) -> TrackResult:
    """FAP frames for every frame of ``track`` (see the module doc for the rules)."""
    frames_in = len(track)
    if frames_in == 0:
        raise TrackingError(f"{track.source}: the track has no frames")
    index, reason = _neutral(track, neutral)
    setup, summary = _setup(track, index, method)
    summary.neutral_reason = reason
    expected, ranges = setup.expected, setup.ranges
    out: list[FapFrame] = []
    held = _Held()
    step = max(1, frames_in // 50)
    for f in range(frames_in):
        values = _frame_values(track, f, index, setup, held, summary)
        values[~expected] = 0.0
        outside = expected & ((values < ranges[:, 0]) | (values > ranges[:, 1]))
        for i in np.flatnonzero(outside):
            summary.out_of_range[int(i) + 1] = summary.out_of_range.get(int(i) + 1, 0) + 1
        held.values = values
        out.append(
            FapFrame(
                values.astype(np.float32),
                expected.copy(),
                number=f,
                timestamp=float(track.times[f]),
            )
        )
        if progress is not None and (f % step == 0 or f == frames_in - 1):
            progress(f + 1, frames_in)
    if held.residuals:
        summary.head_rms = float(np.nanmedian(held.residuals))
    return TrackResult(out, summary)


def rounded(frames: list[FapFrame]) -> list[FapFrame]:
    """Copies with integer FAP values (what a ``.fap`` file stores), half away from zero."""
    out = []
    for fr in frames:
        v = fr.values.astype(np.float64)
        r = np.sign(v) * np.floor(np.abs(v) + 0.5)
        out.append(
            FapFrame(
                r.astype(np.float32),
                fr.mask.copy(),
                fr.viseme,
                fr.expression,
                fr.number,
                fr.timestamp,
            )
        )
    return out
