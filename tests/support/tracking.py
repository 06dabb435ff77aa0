"""A synthetic performer for the tracker tests.

The face (``tests/data/tracking/synthetic_face_mm.json``) is hand-made in mm and in MPEG-4
face axes. :func:`synth_track` moves its feature points by known FAPs (through
``fp_displacements``, the inverse of the extractor), then moves everything rigidly by a known
head rotation about FP 7.1 plus a translation, optionally expresses it in another capture
frame, and adds Gaussian noise.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from client.tracking.faps_from_points import fp_displacements, head_rotation, measure_fapu
from client.tracking.sources import Track
from protocol.faps import AU_RADIANS, Fapu
from protocol.feature_points import FeaturePoint
from tests.support.paths import DATA

TRACKING_DATA = DATA / "tracking"


FACE_FILE = TRACKING_DATA / "synthetic_face_mm.json"


Array = NDArray[np.float64]


@dataclass(frozen=True)
class SynthFace:
    labels: tuple[FeaturePoint, ...]
    points: Array  # (K, 3) mm, face axes
    head_names: tuple[str, ...]
    head: Array  # (H, 3)
    pivot: Array  # (3,) FP 7.1
    inner_lip: frozenset[FeaturePoint]


def load_face(*, outer_lip_only: bool = False, head_markers: int = 4) -> SynthFace:
    """The synthetic face; ``head_markers=3`` keeps the front/left/right triangle only."""
    doc = json.loads(FACE_FILE.read_text(encoding="utf-8"))
    inner = frozenset(FeaturePoint.parse(x) for x in doc["outer_lip_only"])
    items = sorted((FeaturePoint.parse(k), v) for k, v in doc["feature_points"].items())
    if outer_lip_only:
        items = [(fp, v) for fp, v in items if fp not in inner]
    heads = dict(list(doc["head_markers"].items())[:head_markers])
    return SynthFace(
        labels=tuple(fp for fp, _ in items),
        points=np.array([v for _, v in items], dtype=np.float64),
        head_names=tuple(heads),
        head=np.array(list(heads.values()), dtype=np.float64),
        pivot=np.array(doc["pivot_7_1"], dtype=np.float64),
        inner_lip=inner,
    )


def synth_fapu0(face: SynthFace) -> dict[Fapu, float]:
    return measure_fapu(dict(zip(face.labels, face.points, strict=True))).fapu0


def synth_track(
    face: SynthFace,
    faps: Sequence[dict[int, float]],
    head_faps: Sequence[tuple[float, float, float]],
    translations: Sequence[Sequence[float]],
    *,
    noise_mm: float = 0.0,
    seed: int = 0,
    capture: Array | None = None,
    fps: float = 60.0,
) -> Track:
    """Markers of ``len(faps)`` frames.

    ``head_faps`` are (FAP 48, 49, 50) in AU; ``capture`` (3, 3) maps face axes to the capture
    frame (None: capture = face axes). Noise is added to every coordinate of every frame.
    """
    fapu0 = synth_fapu0(face)
    rng = np.random.default_rng(seed)
    row = {fp: i for i, fp in enumerate(face.labels)}
    cap = np.eye(3) if capture is None else capture
    pts, heads = [], []
    for values, angles, t in zip(faps, head_faps, translations, strict=True):
        local = face.points.copy()
        for fp, d in fp_displacements(values, fapu0).items():
            if fp in row:
                local[row[fp]] += d
        r = head_rotation(*(a * AU_RADIANS for a in angles))
        tt = np.asarray(t, dtype=np.float64)
        moved = (local - face.pivot) @ r.T + face.pivot + tt
        head = (face.head - face.pivot) @ r.T + face.pivot + tt
        pts.append(moved @ cap.T)
        heads.append(head @ cap.T)
    points = np.array(pts)
    head_arr = np.array(heads)
    if noise_mm > 0:
        points = points + rng.normal(0.0, noise_mm, points.shape)
        head_arr = head_arr + rng.normal(0.0, noise_mm, head_arr.shape)
    frames = len(faps)
    return Track(
        kind="synthetic",
        source="synthetic",
        labels=face.labels,
        points=points,
        head=head_arr,
        head_names=face.head_names,
        times=np.arange(frames) / fps,
        fps=fps,
        units="mm",
        up=cap @ np.array([0.0, 1.0, 0.0]),
    )


def random_motion(
    rng: np.random.Generator, frames: int, max_deg: float = 12.0, max_mm: float = 30.0
) -> tuple[list[tuple[float, float, float]], list[list[float]]]:
    """Per-frame head FAPs (AU) up to ±max_deg per axis (combined up to ~20°) and shifts.

    Frame 0 is the neutral pose (no rotation, no shift).
    """
    lim = np.radians(max_deg) / AU_RADIANS
    angles: list[tuple[float, float, float]] = [(0.0, 0.0, 0.0)]
    shifts: list[list[float]] = [[0.0, 0.0, 0.0]]
    for _ in range(frames - 1):
        p, y, r = (float(a) for a in rng.uniform(-lim, lim, 3))
        angles.append((p, y, r))
        shifts.append([float(c) for c in rng.uniform(-max_mm, max_mm, 3)])
    return angles, shifts
