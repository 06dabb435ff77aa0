"""Compute a face's weights: check the input, then one table per distinct control set.

The entry point of the initialisation (docs/ALGORITHM.md §2, §4, §5): :func:`compute_weights`.
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from server.core.geodesic import edge_graph
from server.core.weights.control_set import control_set_table
from server.core.weights.params import Metric, ProgressFn, WeightParams
from server.core.weights.tables import Weights, WeightTable
from server.core.weights.two_scale import two_scale_table
from server.errors import WeightsError


def _validate(
    vertices: NDArray[np.floating],
    triangles: NDArray[np.integer],
    fp_vertices: NDArray[np.integer],
    masks: NDArray[np.bool_] | None,
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
    """The inputs of :func:`compute_weights` as (V, 3) float64, (F, 3) int64, (K,) int64 and
    (K, 3) bool, or :class:`WeightsError` naming the first bad vertex, triangle or FP."""
    verts = np.asarray(vertices, dtype=np.float64)
    if verts.ndim != 2 or verts.shape[1] != 3 or verts.shape[0] == 0:
        raise WeightsError(f"vertices must be a non-empty (V, 3) array, got shape {verts.shape}")
    if not np.all(np.isfinite(verts)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(verts), axis=1))[0])
        raise WeightsError(f"vertex {bad} has a non-finite coordinate {verts[bad].tolist()}")
    tri = np.asarray(triangles)
    if tri.ndim != 2 or tri.shape[1] != 3 or not np.issubdtype(tri.dtype, np.integer):
        raise WeightsError(f"triangles must be an (F, 3) integer array, got {tri.shape}")
    tri = tri.astype(np.int64)
    n = verts.shape[0]
    if tri.size and (tri.min() < 0 or tri.max() >= n):
        bad = int(np.flatnonzero((tri < 0).any(1) | (tri >= n).any(1))[0])
        raise WeightsError(
            f"triangle {bad} = {tri[bad].tolist()} references a vertex outside 0..{n - 1}"
        )
    fps = np.asarray(fp_vertices)
    if fps.ndim != 1 or not np.issubdtype(fps.dtype, np.integer):
        raise WeightsError(f"fp_vertices must be a (K,) integer array, got {fps.shape}")
    fps = fps.astype(np.int64)
    if fps.size and (fps.min() < 0 or fps.max() >= n):
        bad = int(np.flatnonzero((fps < 0) | (fps >= n))[0])
        raise WeightsError(
            f"feature point #{bad} is on vertex {int(fps[bad])}, outside the mesh's 0..{n - 1}"
        )
    uniq, counts = np.unique(fps, return_counts=True)
    if np.any(counts > 1):
        v = int(uniq[counts > 1][0])
        who = np.flatnonzero(fps == v).tolist()
        raise WeightsError(
            f"feature points #{who} share vertex {v}: each FP needs its own vertex (fix 9)"
        )
    m = np.ones((fps.size, 3), dtype=np.bool_) if masks is None else np.asarray(masks, bool)
    if m.shape != (fps.size, 3):
        raise WeightsError(f"masks must be ({fps.size}, 3) bool, got {m.shape}")
    return verts, tri, fps, m


def compute_weights(
    vertices: NDArray[np.floating],
    triangles: NDArray[np.integer],
    fp_vertices: NDArray[np.integer],
    masks: NDArray[np.bool_] | None = None,
    params: WeightParams | None = None,
    progress: ProgressFn | None = None,
) -> Weights:
    """Run the initialisation (§2, §4, §5) and return every table.

    ``vertices`` (V, 3) mesh units (float64 inside); ``triangles`` (F, 3) int; ``fp_vertices``
    (K,) int, the vertex of each FP; ``masks`` (K, 3) bool, True where the FP is a control point
    along that axis (default: all); ``params`` default :class:`WeightParams` (robust).

    Raises :class:`WeightsError` for unusable input (non-finite vertices, triangles or FPs out
    of range, two FPs on one vertex).
    """
    params = params or WeightParams()
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    verts, tri, fps, m = _validate(vertices, triangles, fp_vertices, masks)
    graph = edge_graph(verts, tri, unfolded=params.metric is Metric.UNFOLDED)
    timings["graph"] = time.perf_counter() - t0

    tables: list[WeightTable] = []
    keys: dict[tuple[int, ...], int] = {}
    axis_table = np.full(3, -1, dtype=np.int64)
    for axis in range(3):
        control = tuple(int(i) for i in np.flatnonzero(m[:, axis]))
        if not control:
            continue
        if control not in keys:
            keys[control] = len(tables)
            build = two_scale_table if params.two_scale else control_set_table
            tables.append(
                build(
                    verts,
                    graph,
                    fps,
                    np.asarray(control, dtype=np.int64),
                    params,
                    timings,
                    progress,
                )
            )
        axis_table[axis] = keys[control]
    timings["total"] = time.perf_counter() - t0
    return Weights(verts.shape[0], fps, m, params, tables, axis_table, timings)
