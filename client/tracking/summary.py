"""What a tracking run did: the summary printed to stderr and kept for tests (docs/TRACKING.md
§9)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from protocol.faps import Fapu
from protocol.feature_points import FeaturePoint
from protocol.frame import FapFrame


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
        fit: ``model`` (bounded least squares under ``semantics``, docs/TRACKING.md §10) or
            ``direct`` (the one-axis readout, §5).
        semantics: the name of the FAP semantics the FAPs were chosen under.
        model_points: what the model fit matched (e.g. "468 landmarks"), empty for direct.
        model_rms: median RMS residual of the model fit (capture units).
        smoothing: the time constant of the causal smoothing (s), 0 for none.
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
    fit: str = "direct"
    semantics: str = "standard"
    model_points: str = ""
    model_rms: float = math.nan
    smoothing: float = 0.0

    def lines(self) -> list[str]:
        """Human-readable report lines."""
        fapu = ", ".join(f"{u.value}0={v:.4g}" for u, v in self.fapu0.items())
        out = [
            f"{self.kind} track {self.source}: {self.frames} frames at {self.fps:g} fps",
            f"neutral frame {self.neutral} ({self.neutral_reason}); head motion: {self.method}",
            f"FAPU0 [{self.units}]: {fapu}",
            f"FAPs produced ({len(self.produced)}): {_ranges(self.produced)}",
            f"head-fit residual (median RMS): {self.head_rms:.3g} {self.units}",
            self._fit_line(),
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

    def _fit_line(self) -> str:
        if self.fit == "direct":
            return "FAPs read directly off their feature points (standard semantics)"
        smooth = f", smoothed over {self.smoothing:g} s" if self.smoothing else ""
        return (
            f"FAPs fitted to {self.model_points} under the {self.semantics!r} semantics "
            f"(median residual {self.model_rms:.3g} {self.units}){smooth}"
        )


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
