"""The capture score: how much of a performer's motion the face on screen shows.

For one take (docs/TRACKING.md §13): the truth is the video's own landmarks, each frame
similarity-aligned onto the canonical face on the stable landmarks (head motion left out,
``server.bench.fidelity.track.aligned_track``); the prediction is the demo face the server
deforms from the tracker's FAPs, head rotation (FAPs 48-50) left out. Both are centred on the
take's mean (a neutral frame's offset cancels), and scored on the vertices that are not feature
points:

    error           = mean over frames and vertices of |prediction − truth|   (mesh units, cm)
    motion captured = 1 − error / error of showing no motion (|truth| alone)

1 is a perfect copy, 0 is a face that does not move, and below 0 moves wrongly. The same per
face region (the region of a vertex is that of its nearest feature point).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def motion_captured(
    predicted: Array, truth: Array, scored: NDArray[np.int64]
) -> tuple[float, float, float]:
    """(motion captured, error, error of no motion) over the ``scored`` vertices of (T, V, 3)
    predictions and truth (module doc)."""
    p = predicted[:, scored] - predicted[:, scored].mean(axis=0)
    t = truth[:, scored] - truth[:, scored].mean(axis=0)
    error = float(np.linalg.norm(p - t, axis=-1).mean())
    still = float(np.linalg.norm(t, axis=-1).mean())
    return (1.0 - error / still if still > 0 else float("nan")), error, still


def score(
    predicted: Array,
    truth: Array,
    fp_vertices: NDArray[np.int64],
    regions: dict[str, NDArray[np.int64]],
) -> dict[str, Any]:
    """The take's motion captured, error and no-motion error (cm), and per region."""
    mask = np.ones(truth.shape[1], dtype=np.bool_)
    mask[fp_vertices] = False
    captured, error, still = motion_captured(predicted, truth, np.flatnonzero(mask))
    per_region = {}
    for region, idx in regions.items():
        sel = idx[mask[idx]]
        if len(sel):
            per_region[region] = round(motion_captured(predicted, truth, sel)[0], 4)
    return {
        "motion_captured": round(captured, 4),
        "error_cm": round(error, 5),
        "no_motion_error_cm": round(still, 5),
        "regions": per_region,
    }


def fap_vertex_map(faps: Array, truth: Array) -> Array:
    """The in-sample bound: the least-squares linear map (with offset) from (T, 68) FAP values
    to (T, V, 3) vertex positions, applied to the same frames: how much of the motion the FAP
    values carry at all, whatever a semantics makes of them."""
    x = np.hstack([faps, np.ones((len(faps), 1))])
    y = truth.reshape(len(truth), -1)
    coef, *_ = np.linalg.lstsq(x, y, rcond=None)
    return np.asarray((x @ coef).reshape(truth.shape))
