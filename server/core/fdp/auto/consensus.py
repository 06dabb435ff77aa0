"""Many views, one answer: fuse each landmark's surface points, and say how sure it is.

Per landmark, every view that saw its surface from the front (normal towards the camera)
gives a point; the fused point is the coordinate-wise median of those points, and its spread
(the median distance of the views' points to it, × the eye distance) drives the confidence.
A mesh that is its own mirror image (most sculpts, many scans) then gets each left landmark
averaged with its right twin's mirror image (:func:`symmetrise`): MediaPipe's errors on the two
sides are independent, and the mirror halves them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from server.core.fdp.auto.landmarks import MIDLINE, MIRROR_PAIRS
from server.core.fdp.auto.views import ViewResult

FACING = 0.25
"""A view counts for a landmark when the surface normal there faces it at least this much
(cosine); a landmark no view sees that well takes every view."""
SYMMETRY_TOLERANCE = 0.01
"""A mesh is its own mirror image when its vertices' mirror images lie within this
(× the head's size, median) of the mesh."""


@dataclass(frozen=True, slots=True)
class Fused:
    """(478, 3) fused surface points, (478,) spread × the eye distance, (478,) number of
    views used, (478,) fraction of those views in which the landmark fell into a hole."""

    points: NDArray[np.float64]
    spread: NDArray[np.float64]
    views: NDArray[np.int64]
    snapped: NDArray[np.float64]


def fuse(views: list[ViewResult], normals_at: NDArray[np.float64], iod: float) -> Fused:
    """Fuse ``views`` (normals_at: (K, 478, 3) unit surface normals at each view's points)."""
    pts = np.stack([v.points for v in views])  # (K, N, 3)
    forward = np.stack([v.rotation[2] for v in views])  # (K, 3)
    facing = np.einsum("knd,kd->kn", normals_at, forward)
    use = np.abs(facing) >= FACING
    none = ~use.any(axis=0)
    use[:, none] = True
    masked = np.where(use[:, :, None], pts, np.nan)
    fused = np.nanmedian(masked, axis=0)
    dist = np.linalg.norm(pts - fused[None], axis=2)
    spread = np.nanmedian(np.where(use, dist, np.nan), axis=0) / max(iod, 1e-12)
    snapped = np.stack([v.snapped for v in views]).astype(np.float64)
    hole = np.nansum(np.where(use, snapped, np.nan), axis=0) / use.sum(axis=0)
    return Fused(fused, spread, use.sum(axis=0).astype(np.int64), hole)


def mirror_plane(
    vertices: NDArray[np.float64],
    frame: NDArray[np.float64],
    points: NDArray[np.float64],
    size: float,
) -> tuple[NDArray[np.float64], float, bool]:
    """The face's midline plane (unit normal along the face's left, offset) and whether
    (V, 3) ``vertices`` are their own mirror image in it.

    Two normals are tried: the face's left as the views saw it, and the mesh axis nearest it
    (a modelled head is usually symmetric about an axis plane, and the views' estimate is a
    few degrees off, which is enough to miss the symmetry of a big head). The offset is the
    median of the midline landmarks of (478, 3) ``points``.
    """
    axis = np.zeros(3)
    k = int(np.argmax(np.abs(frame[0])))
    axis[k] = np.sign(frame[0][k])
    best: tuple[NDArray[np.float64], float, float] | None = None
    for normal in (axis, frame[0]):
        offset = float(np.median(points[list(MIDLINE)] @ normal))
        residual = _mirror_residual(vertices, normal, offset)
        if best is None or residual < best[2]:
            best = (normal, offset, residual)
    assert best is not None
    return best[0], best[1], bool(best[2] < SYMMETRY_TOLERANCE * size)


def _mirror_residual(
    vertices: NDArray[np.float64], normal: NDArray[np.float64], offset: float
) -> float:
    """Median distance from the mirror image of (a sample of) ``vertices`` to the mesh."""
    from scipy.spatial import cKDTree

    step = max(1, len(vertices) // 5000)
    sample = vertices[::step]
    mirrored = sample - 2.0 * ((sample @ normal) - offset)[:, None] * normal
    dist, _ = cKDTree(vertices).query(mirrored)
    return float(np.median(dist))


def symmetrise(fused: Fused, normal: NDArray[np.float64], offset: float) -> Fused:
    """Each mirror pair averaged with its twin's mirror image; midline points put on the plane."""
    pts = fused.points.copy()
    spread = fused.spread.copy()

    def mirror(p: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(p - 2.0 * (float(p @ normal) - offset) * normal, dtype=np.float64)

    for right, left in _all_pairs():
        a, b = pts[right].copy(), pts[left].copy()
        pts[right] = (a + mirror(b)) / 2.0
        pts[left] = mirror(pts[right])
        spread[right] = spread[left] = (fused.spread[right] + fused.spread[left]) / 2.0
    for m in MIDLINE:
        pts[m] = pts[m] - (float(pts[m] @ normal) - offset) * normal
    return Fused(pts, spread, fused.views, fused.snapped)


def _all_pairs() -> list[tuple[int, int]]:
    """(right, left) landmark twins: the named pairs and those of the feature-point map."""
    from server.core.fdp.auto.landmarks import feature_landmarks

    pairs = dict(MIRROR_PAIRS)
    marks = feature_landmarks()
    for fp, lm in marks.items():
        if fp.side < 0:
            twin = fp.mirror
            if twin in marks:
                pairs.setdefault(lm, marks[twin])
    return sorted(pairs.items())
