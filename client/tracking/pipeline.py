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
from client.tracking.solver import smooth
from client.tracking.sources import Track
from client.tracking.summary import TrackResult, TrackSummary
from protocol.faps import FAPS, NUM_FAPS, fap_index
from protocol.feature_points import FeaturePoint
from protocol.frame import FapFrame
from protocol.semantics import FapSemantics

Array = NDArray[np.float64]
Progress = Callable[[int, int], None]
"""``progress(done, total)`` called every few frames and at the end."""

NEUTRAL_MOUTH_TOLERANCE = 0.01
"""Mouth gaps within this fraction of the head radius of the smallest count as closed."""

NEUTRAL_SMOOTHING = 5
"""Frames of the running median applied to the mouth and eye measures before choosing."""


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
) -> tuple[Array, Array | None]:
    """(68,) FAP values of frame ``f``, lost data held from earlier frames (see the module
    doc), and its (K, 3) compensated feature points (None without a face); what was held is
    noted in ``summary``."""
    pts, head = track.points[f], track.head[f]
    if not (np.isfinite(pts).any() or np.isfinite(head).any()):
        summary.no_face.append(f)
        return held.values.copy(), None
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
    return values, comp


def _track_points(
    track: Track, index: int, method: Method, progress: Progress | None
) -> tuple[Array, NDArray[np.bool_], TrackSummary, Array]:
    """The one-axis readout of every frame: (F, 68) values, the (68,) mask, the summary and
    the (F, K, 3) compensated feature points (NaN without a face)."""
    setup, summary = _setup(track, index, method)
    frames_in = len(track)
    values = np.zeros((frames_in, NUM_FAPS))
    comp = np.full(track.points.shape, np.nan)
    held = _Held()
    step = max(1, frames_in // 50)
    for f in range(frames_in):
        row, points = _frame_values(track, f, index, setup, held, summary)
        row[~setup.expected] = 0.0
        held.values = values[f] = row
        if points is not None:
            comp[f] = points
        if progress is not None and (f % step == 0 or f == frames_in - 1):
            progress(f + 1, frames_in)
    if held.residuals:
        summary.head_rms = float(np.nanmedian(held.residuals))
    return values, setup.expected, summary, comp


def _refit_points(
    track: Track,
    index: int,
    semantics: FapSemantics,
    readout: tuple[Array, NDArray[np.bool_], Array],
    summary: TrackSummary,
) -> tuple[Array, NDArray[np.bool_]]:
    """The translational FAPs of a feature-point track chosen by the model fit under
    ``semantics`` (``client.tracking.model_tracking.point_fit``); gaze and head FAPs kept."""
    from client.tracking.model_tracking import point_fit, translation_mask

    values, expected, comp = readout
    fit = point_fit(
        comp - comp[index], track.labels, summary.fapu0, semantics, use_depth=track.use_depth
    )
    moved = translation_mask()
    out = np.where(moved, 0.0, values)
    cols = [n - 1 for n in fit.faps]
    out[:, cols] = fit.values[:, cols]
    mask = expected & ~moved
    mask[cols] = True
    summary.produced = tuple(int(i) + 1 for i in np.flatnonzero(mask))
    summary.derived = {}
    summary.skipped = {n: why for n, why in summary.skipped.items() if not moved[n - 1]}
    summary.model_points = f"{len(track.labels)} feature points"
    summary.model_rms = float(np.nanmedian(fit.rms))
    return out, mask


def _frames(
    track: Track, values: Array, expected: NDArray[np.bool_], summary: TrackSummary
) -> list[FapFrame]:
    """One frame per row at its capture time, every frame with the same mask; values outside
    a FAP's standard range are counted in ``summary``."""
    ranges = np.array([FAPS[i].value_range for i in range(NUM_FAPS)], dtype=np.float64)
    out: list[FapFrame] = []
    for f, row in enumerate(values):
        outside = expected & ((row < ranges[:, 0]) | (row > ranges[:, 1]))
        for i in np.flatnonzero(outside):
            summary.out_of_range[int(i) + 1] = summary.out_of_range.get(int(i) + 1, 0) + 1
        out.append(
            FapFrame(
                np.where(expected, row, 0.0).astype(np.float32),
                expected.copy(),
                number=f,
                timestamp=float(track.times[f]),
            )
        )
    return out


def track_faps(
    track: Track,
    *,
    neutral: int | None = None,
    method: Method = "kabsch",
    progress: Progress | None = None,
    semantics: str | FapSemantics | None = None,
    fit: str | None = None,
    smoothing: float = 0.0,
) -> TrackResult:
    """FAP frames for every frame of ``track`` (see the module doc for the rules).

    ``fit`` ``"model"`` (default) chooses the FAPs under ``semantics`` (default: the shipped
    calibrated one) by the model fit of docs/TRACKING.md §10, over all landmarks when the track
    has them; ``"direct"`` reads each FAP off its feature point (standard semantics, §5).
    ``smoothing`` > 0: a causal exponential smoothing of that time constant (seconds).
    """
    from client.tracking.model_tracking import resolve_fit

    if len(track) == 0:
        raise TrackingError(f"{track.source}: the track has no frames")
    kind, chosen = resolve_fit(fit, semantics)
    index, reason = _neutral(track, neutral)
    if kind == "model" and track.landmarks is not None:
        from client.tracking.model_pipeline import track_landmarks

        values, expected, summary = track_landmarks(track, index, chosen, method, progress)
    else:
        values, expected, summary, comp = _track_points(track, index, method, progress)
        if kind == "model":
            values, expected = _refit_points(
                track, index, chosen, (values, expected, comp), summary
            )
    summary.neutral_reason = reason
    summary.fit, summary.semantics = kind, chosen.name
    if smoothing:
        values = smooth(values, track.times, smoothing)
        summary.smoothing = smoothing
    return TrackResult(_frames(track, values, expected, summary), summary)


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
