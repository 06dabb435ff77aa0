"""The deformers ``facecast bench fidelity`` scores beside the paper's modes.

Each maps (K, 3) feature-point displacements to (V, 3) vertex displacements (mesh units): an
Xface-style Euclidean raised cosine, RBF splines (thin-plate and 3-D biharmonic), and two bounds
fitted on tracked frames (a least-squares linear map, and per-vertex convex weights over the
paper's supports). :func:`fap_filtered` feeds any of them only what a FAP stream carries.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from protocol.feature_points import FeaturePoint
from server.bench.fidelity.track import Array

Deformer = Callable[[Array], Array]
"""Maps (K, 3) feature-point displacements to (V, 3) vertex displacements (mesh units)."""


def fitted_local_convex(
    fit_fp: Array, fit_all: Array, support: NDArray[np.bool_], fp_vertices: NDArray[np.int64]
) -> Deformer:
    """Best per-vertex weights of the paper's form, fitted on frames: non-negative, summing to
    one, over the FPs ``support[v]`` (V, K) that may influence vertex v; FPs move exactly.

    The gap between this and a hand-built deformer with the same support is the cost of the
    weight *shape* (eqs. 2-5), not of where the FPs are.
    """
    from scipy.optimize import nnls

    v_count, k = support.shape
    coef = np.zeros((v_count, k))
    penalty = 10.0 * float(np.abs(fit_fp).max() or 1.0)  # enforces sum = 1 softly
    for v in range(v_count):
        cols = np.flatnonzero(support[v])
        if cols.size == 0:
            continue
        a = fit_fp[:, cols, :].transpose(0, 2, 1).reshape(-1, cols.size)
        b = fit_all[:, v, :].reshape(-1)
        a = np.vstack([a, np.full((1, cols.size), penalty)])
        b = np.concatenate([b, [penalty]])
        coef[v, cols] = nnls(a, b)[0]
    coef[fp_vertices] = 0.0
    coef[fp_vertices, np.arange(len(fp_vertices))] = 1.0

    def deform(d: Array) -> Array:
        return np.asarray(coef @ d)

    return deform


def fap_expressible(points: tuple[FeaturePoint, ...]) -> tuple[NDArray[np.bool_], Array]:
    """What a FAP stream can say about each FP: (K, 3) axes some translational low-level FAP
    moves it along, and (K, 3) the only allowed sign there (0 = both; unidirectional FAPs such
    as open_jaw move one way only). FPs no FAP moves (2.11-2.14, most of 9.x, 11.x) are anchors.
    """
    from protocol.faps import FAPS, Motion

    row = {p: k for k, p in enumerate(points)}
    axes = np.zeros((len(points), 3), dtype=np.bool_)
    sign = np.zeros((len(points), 3))
    for f in FAPS:
        if f.motion is not Motion.TRANSLATION or f.axis is None:
            continue
        for point in f.feature_points:
            k = row.get(point)
            if k is not None:
                axes[k, int(f.axis)] = True
                sign[k, int(f.axis)] = float(f.sign) if f.unidirectional else 0.0
    return axes, sign


def fap_filtered(deformer: Deformer, axes: NDArray[np.bool_], sign: Array) -> Deformer:
    """``deformer`` fed only the FP motion a FAP stream carries (see :func:`fap_expressible`)."""

    def deform(d: Array) -> Array:
        kept = np.where(axes, d, 0.0)
        kept = np.where((sign != 0) & (kept * sign < 0), 0.0, kept)
        return deformer(kept)

    return deform


def raised_cosine_deformer(neutral: Array, fp_vertices: NDArray[np.int64]) -> Deformer:
    """Xface-style: each FP pushes vertices within its radius by (1 + cos(pi d / r)) / 2."""
    fp_pos = neutral[fp_vertices]
    pair = np.linalg.norm(fp_pos[:, None] - fp_pos[None], axis=-1)
    np.fill_diagonal(pair, np.inf)
    radius = pair.min(axis=1)
    dist = np.linalg.norm(neutral[:, None] - fp_pos[None], axis=-1)
    weights = np.where(dist < radius, 0.5 * (1.0 + np.cos(np.pi * dist / radius)), 0.0)

    def deform(d: Array) -> Array:
        return np.asarray(weights @ d)

    return deform


def thin_plate_deformer(
    neutral: Array, fp_vertices: NDArray[np.int64], kernel: str = "thin_plate_spline"
) -> Deformer:
    """RBF interpolation of the FP displacements over all vertices (scipy, linear polynomial).

    ``thin_plate_spline`` (r² log r) is the issue's baseline; it minimises bending energy in
    2-D. ``linear`` (r) is the 3-D polyharmonic (biharmonic) spline, the stronger baseline for
    points in space, reported beside it.
    """
    from scipy.interpolate import RBFInterpolator

    fp_pos = neutral[fp_vertices]

    def deform(d: Array) -> Array:
        return np.asarray(RBFInterpolator(fp_pos, d, kernel=kernel)(neutral))

    return deform


def fitted_linear_bound(fit_fp: Array, fit_all: Array) -> Deformer:
    """Least-squares (minimum-norm) linear map from (K, 3) FP to (V, 3) vertex displacements."""
    x = fit_fp.reshape(len(fit_fp), -1)
    y = fit_all.reshape(len(fit_all), -1)
    coef, *_ = np.linalg.lstsq(x, y, rcond=None)
    vertex_count = fit_all.shape[1]

    def deform(d: Array) -> Array:
        return np.asarray((d.reshape(1, -1) @ coef).reshape(vertex_count, 3))

    return deform
