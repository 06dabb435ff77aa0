"""Scoring a deformer against tracked ground truth: error over the non-FP vertices, per face
region, and the frames where the lips cross."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.feature_points import FeaturePoint
from server.bench.fidelity.deformers import Deformer
from server.bench.fidelity.track import Array

# Inner-lip contour as (upper, lower) vertex pairs facing each other across the mouth slit.
INNER_LIP_PAIRS: tuple[tuple[int, int], ...] = (
    (191, 95),
    (80, 88),
    (81, 178),
    (82, 87),
    (13, 14),
    (312, 317),
    (311, 402),
    (310, 318),
    (415, 324),
)


# Region of a vertex = region of its nearest feature point (Euclidean, neutral pose).
_REGION_OF_GROUP = {3: "eyes", 4: "brows", 5: "cheeks", 8: "lips", 9: "nose", 11: "forehead"}


REGIONS: tuple[str, ...] = ("lips", "eyes", "brows", "cheeks", "jaw", "nose", "forehead")


def region_of(point: FeaturePoint) -> str:
    if point.group == 2:
        return "lips" if 2 <= point.index <= 9 else "jaw"
    return _REGION_OF_GROUP.get(point.group, "other")


def lip_crossings(neutral: Array, predicted: Array) -> bool:
    """True when some upper inner-lip vertex ends up below its lower partner."""
    pos = neutral + predicted
    upper = np.array([u for u, _ in INNER_LIP_PAIRS])
    lower = np.array([lo for _, lo in INNER_LIP_PAIRS])
    return bool(np.any(pos[upper, 1] < pos[lower, 1] - 1e-6))


def score(
    name: str,
    deformer: Deformer,
    truth: Array,
    fp_vertices: NDArray[np.int64],
    neutral: Array,
    regions: dict[str, NDArray[np.int64]],
    ipd: float,
) -> dict[str, Any]:
    """Mean / p95 error over non-FP vertices, per region, and the lip-crossing frame count."""
    mask = np.ones(truth.shape[1], dtype=bool)
    mask[fp_vertices] = False
    errors = np.empty(truth.shape[:2])
    crossings = 0
    for i, frame_truth in enumerate(truth):
        predicted = deformer(frame_truth[fp_vertices])
        errors[i] = np.linalg.norm(predicted - frame_truth, axis=1)
        crossings += lip_crossings(neutral, predicted)
    scored = errors[:, mask]
    result: dict[str, Any] = {
        "deformer": name,
        "mean": float(scored.mean()),
        "p95": float(np.percentile(scored, 95)),
        "mean_ipd": float(scored.mean() / ipd),
        "p95_ipd": float(np.percentile(scored, 95) / ipd),
        "lip_crossing_frames": int(crossings),
        "regions": {},
    }
    for region, idx in regions.items():
        sel = idx[mask[idx]]
        if len(sel):
            result["regions"][region] = float(errors[:, sel].mean())
    return result


def vertex_regions(
    neutral: Array, fp_vertices: NDArray[np.int64], points: tuple[FeaturePoint, ...]
) -> dict[str, NDArray[np.int64]]:
    fp_pos = neutral[fp_vertices]
    nearest = np.argmin(np.linalg.norm(neutral[:, None] - fp_pos[None], axis=-1), axis=1)
    names = np.array([region_of(p) for p in points])
    per_vertex = names[nearest]
    return {r: np.flatnonzero(per_vertex == r) for r in REGIONS if np.any(per_vertex == r)}
