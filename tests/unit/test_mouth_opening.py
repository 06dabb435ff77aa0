"""Opening the mouth leaves the upper lip still: the paper's reason for surface distance.

Drive FAP 3 (open_jaw) = 315 and the lower-lip raisers 5, 10, 11, 52, 57, 58 = -368 (all else 0).
No upper-lip vertex in the middle half of the mouth's width (inner or outer contour, FPs
excluded; plus the whole upper-lip skin there) may move more than 5 % of the lower lip's motion
(FP 2.3). Checked on the demo face and on the Greta head, in all three modes; a
Euclidean-radius raised-cosine deformer (Xface's kind), given the smallest radius at which it
moves the lower lip usefully (every middle lower-lip vertex by >= 50 % of FP 2.3's motion),
fails the same check.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from protocol.faps import Fapu
from protocol.feature_points import FeaturePoint
from server.errors import MeshError
from server.face import Face
from server.geodesic import distances_from, edge_graph
from server.weights import Mode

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


@pytest.fixture(scope="module")
def demo_faces() -> dict[Mode, Face]:
    try:
        return {m: Face.demo(m) for m in Mode}
    except MeshError as exc:
        pytest.skip(str(exc))


@pytest.fixture(scope="module")
def greta_faces(realdata: Path) -> dict[Mode, Face]:
    from server.fdp import compute_fapu0, detach_far_points, load_fdp
    from server.mesh import load_mesh

    folder = realdata / "meshes" / "greta_head"
    mesh = load_mesh(folder / "greta_head.obj")
    fdp = load_fdp(folder / "greta_FDPs.txt", mesh)
    detach_far_points(fdp, mesh)  # the tongue points float in an empty mouth
    if Fapu.MNS not in compute_fapu0(fdp, mesh.vertices, partial=True):
        # greta_FDPs.txt has no 9.15 (nose bottom): use the nostril borders' height instead.
        x = mesh.vertices
        nose_y = (x[fdp.vertex("9.1"), 1] + x[fdp.vertex("9.2"), 1]) / 2
        fdp.fapu0[Fapu.MNS] = float(nose_y - x[fdp.vertex("2.2"), 1])
    return {m: Face.from_parts(mesh, fdp, mode=m) for m in Mode}


@pytest.mark.parametrize("mode", list(Mode), ids=[m.value for m in Mode])
def test_demo_face_inner_contour(demo_faces: dict[Mode, Face], mode: Mode) -> None:
    face = demo_faces[mode]
    lips = inner_lips(face)
    d = face.deform(FRAME)
    assert_upper_lip_still(face, lips, d)
    assert np.linalg.norm(d[lips.lower], axis=1).min() >= 0.5 * lower_lip_motion(face, d)


@pytest.mark.parametrize("mode", list(Mode), ids=[m.value for m in Mode])
def test_demo_face_upper_lip_skin(demo_faces: dict[Mode, Face], mode: Mode) -> None:
    face = demo_faces[mode]
    band = upper_lip_band(face)
    assert len(band) >= 10
    assert_upper_lip_still(face, Lips(band, []), face.deform(FRAME))


@pytest.mark.parametrize("mode", list(Mode), ids=[m.value for m in Mode])
def test_greta_head(greta_faces: dict[Mode, Face], mode: Mode) -> None:
    face = greta_faces[mode]
    lips = inner_lips(face)
    assert len(lips.upper) >= 3
    d = face.deform(FRAME)
    assert_upper_lip_still(face, lips, d)
    assert np.linalg.norm(d[lips.lower], axis=1).min() >= 0.5 * lower_lip_motion(face, d)
    band = upper_lip_band(face)
    assert len(band) >= 10
    assert_upper_lip_still(face, Lips(band, []), d)


def test_raised_cosine_fails_on_demo_face(demo_faces: dict[Mode, Face]) -> None:
    face = demo_faces[Mode.ROBUST]
    assert_raised_cosine_fails(face, inner_lips(face))


def test_raised_cosine_fails_on_greta(greta_faces: dict[Mode, Face]) -> None:
    face = greta_faces[Mode.ROBUST]
    assert_raised_cosine_fails(face, inner_lips(face))
