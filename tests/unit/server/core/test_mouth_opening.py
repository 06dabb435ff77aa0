"""Opening the mouth leaves the upper lip still: the paper's reason for surface distance.

Drive FAP 3 (open_jaw) = 315 and the lower-lip raisers 5, 10, 11, 52, 57, 58 = -368 (all else 0).
No upper-lip vertex in the middle half of the mouth's width (inner or outer contour, FPs
excluded; plus the whole upper-lip skin there) may move more than 5 % of the lower lip's motion
(FP 2.3). Checked on the demo face and on the Greta head, in all three modes, under the default
(calibrated) FAP semantics and, on the demo face, the standard one; a
Euclidean-radius raised-cosine deformer (Xface's kind), given the smallest radius at which it
moves the lower lip usefully (every middle lower-lip vertex by >= 50 % of FP 2.3's motion),
fails the same check.
"""

from __future__ import annotations

import numpy as np
import pytest

from protocol.faps import Fapu
from server.core.face import Face
from server.core.weights.params import Mode
from server.errors import MeshError
from tests.support.lips import (
    FRAME,
    Lips,
    assert_raised_cosine_fails,
    assert_upper_lip_still,
    inner_lips,
    lower_lip_motion,
    upper_lip_band,
)
from tests.support.paths import SAMPLES


@pytest.fixture(scope="module")
def demo_faces() -> dict[Mode, Face]:
    """The demo face in every mode, under the default (calibrated) semantics."""
    try:
        return {m: Face.demo(m) for m in Mode}
    except MeshError as exc:
        pytest.skip(str(exc))


@pytest.mark.parametrize("semantics", ["standard", "calibrated"])
def test_demo_face_under_either_semantics(semantics: str) -> None:
    """The invariant holds whatever the semantics: the calibrated one's jaw and lower-lip
    FAPs never move an upper-lip point (client/tracking/calibration_prior.py)."""
    face = Face.demo(semantics=semantics)
    d = face.deform(FRAME)
    assert_upper_lip_still(face, inner_lips(face), d)
    assert_upper_lip_still(face, Lips(upper_lip_band(face), []), d)


@pytest.fixture(scope="module")
def greta_faces() -> dict[Mode, Face]:
    from server.core.fdp.model import compute_fapu0, detach_far_points, load_fdp
    from server.core.mesh import load_mesh

    folder = SAMPLES / "greta"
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
