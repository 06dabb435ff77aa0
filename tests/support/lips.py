"""The mouth-opening check: the upper lip stays still while the jaw and lower lip move.

Drive FAP 3 (open_jaw) = 315 and the lower-lip raisers 5, 10, 11, 52, 57, 58 = -368 (all else 0,
:data:`FRAME`). No upper-lip vertex in the middle half of the mouth's width (inner or outer
contour, FPs excluded; plus the whole upper-lip skin there) may move more than :data:`LIMIT`
(5 %) of the lower lip's motion (FP 2.3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from numpy.typing import NDArray

from protocol.faps import Fapu
from protocol.feature_points import FeaturePoint
from server.core.face import Face
from server.core.geodesic import distances_from, edge_graph

FRAME = {3: 315.0, 5: -368.0, 10: -368.0, 11: -368.0, 52: -368.0, 57: -368.0, 58: -368.0}


LIMIT = 0.05


@dataclass
class Lips:
    upper: list[int]  # upper-lip contour vertices, middle half, FPs excluded
    lower: list[int]


def _middle(face: Face, arc: list[int], centre: float, quarter: float) -> list[int]:
    x = face.mesh.vertices[:, 0]
    fps = {p.vertex for p in face.fdp.points.values()}
    return [v for v in arc if abs(x[v] - centre) <= quarter and v not in fps]


def _split(loop: list[int], x: NDArray[np.float64]) -> tuple[list[int], list[int], float, float]:
    """Cut a closed loop at its extreme-x vertices (the corners).

    Returns the two arcs, the mouth's centre x and a quarter of its width.
    """
    start = int(np.argmax(x[loop]))
    loop = loop[start:] + loop[:start]
    b = int(np.argmin(x[loop]))
    left, right = x[loop[0]], x[loop[b]]
    return loop[: b + 1], [*loop[b:], loop[0]], (left + right) / 2, (left - right) / 4


def inner_lips(face: Face) -> Lips:
    """The mouth opening's boundary loop, split into upper and lower arcs by topology."""
    mesh = face.mesh
    graph = edge_graph(mesh.vertices, mesh.faces)
    up_fp, low_fp = face.feature_point_vertex("2.2"), face.feature_point_vertex("2.3")
    d_up, d_low = distances_from(graph, np.array([up_fp, low_fp]))
    loop = min(mesh.boundary_loops(), key=lambda lp: d_up[lp].min() + d_low[lp].min())
    a, b, centre, quarter = _split([int(v) for v in loop], mesh.vertices[:, 0])
    upper, lower = (a, b) if d_up[a].min() < d_up[b].min() else (b, a)
    return Lips(_middle(face, upper, centre, quarter), _middle(face, lower, centre, quarter))


def upper_lip_band(face: Face) -> list[int]:
    """Every vertex of the upper lip's skin in the middle half of the mouth: between the mouth
    line (FP 2.2's height) and the bottom of the nose, nearer (on the surface) to 2.2 than to
    2.3, FPs excluded.

    On the demo face every outer-contour vertex in the middle half is itself an FP (8.1, 8.5,
    8.6, 8.9, 8.10), so the outer contour is checked through this band, which contains it.
    """
    mesh = face.mesh
    x = mesh.vertices
    graph = edge_graph(x, mesh.faces)
    up_fp, low_fp = face.feature_point_vertex("2.2"), face.feature_point_vertex("2.3")
    d_up, d_low = distances_from(graph, np.array([up_fp, low_fp]))
    left, right = x[face.feature_point_vertex("8.3")], x[face.feature_point_vertex("8.4")]
    centre, quarter = (left[0] + right[0]) / 2, (left[0] - right[0]) / 4
    nose = face.fdp.position("9.15", x)
    if nose is None:  # greta_FDPs.txt has no 9.15: the nostril borders are as high
        nose = (x[face.feature_point_vertex("9.1")] + x[face.feature_point_vertex("9.2")]) / 2
    fps = {p.vertex for p in face.fdp.points.values()}
    band = (
        (np.abs(x[:, 0] - centre) <= quarter)
        & (x[:, 1] >= x[up_fp, 1])
        & (x[:, 1] < nose[1])
        & (d_up < d_low)
    )
    return [int(v) for v in np.flatnonzero(band) if int(v) not in fps]


def lower_lip_motion(face: Face, d: NDArray[np.float32]) -> float:
    return float(np.linalg.norm(d[face.feature_point_vertex("2.3")]))


def assert_upper_lip_still(face: Face, lips: Lips, d: NDArray[np.float32]) -> float:
    assert lips.upper, "no upper-lip vertices to check"
    low = lower_lip_motion(face, d)
    assert low > 0.1 * face.fapu[Fapu.MNS] * 1024  # the lower lip really moved
    upper = float(np.linalg.norm(d[lips.upper], axis=1).max())
    assert upper <= LIMIT * low, f"upper lip moved {upper / low:.1%} of the lower lip"
    return upper / low


def raised_cosine(face: Face, radius: float) -> NDArray[np.float64]:
    """Xface-style deformer: each moving FP drags every vertex within a Euclidean radius."""
    x = face.mesh.vertices
    disp = face.operator.fp_displacements(face.fap_values(FRAME)).astype(np.float64)
    out = np.zeros_like(x)
    for k, v in enumerate(face.weights.fp_vertices):
        if np.any(disp[k]):
            dist = np.linalg.norm(x - x[v], axis=1)
            w = np.where(dist < radius, 0.5 * (1.0 + np.cos(np.pi * dist / radius)), 0.0)
            out += w[:, None] * disp[k]
    return out


def assert_raised_cosine_fails(face: Face, lips: Lips) -> None:
    low = float(np.linalg.norm(face.operator.fp_displacements(face.fap_values(FRAME))[
        face.feature_points.index(FeaturePoint(2, 3))]))  # fmt: skip
    for radius in np.geomspace(0.005, 1.0, 60) * face.bbox_diagonal:
        d = raised_cosine(face, radius)
        if np.linalg.norm(d[lips.lower], axis=1).min() >= 0.5 * low:
            ratio = float(np.linalg.norm(d[lips.upper], axis=1).max()) / low
            assert ratio > LIMIT, f"raised cosine (r = {radius:.3g}) unexpectedly passes"
            return
    pytest.fail("the raised cosine never moved the lower lip usefully")
