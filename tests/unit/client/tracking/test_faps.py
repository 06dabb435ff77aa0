"""FAPs from compensated points: docs/TRACKING.md §5.5 checks, head angles, FAPU, face axes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from client.errors import TrackingError
from client.tracking.faps_from_points import (
    INNER_FROM_OUTER,
    FapExtractor,
    face_axes,
    fp_displacements,
    head_angles,
    head_faps,
    head_rotation,
    measure_fapu,
)
from client.tracking.headmotion import METHODS, Method
from client.tracking.pipeline import choose_neutral, rounded, track_faps
from protocol.faps import AU_RADIANS, FAPS, Fapu, fap, fap_index
from protocol.feature_points import FeaturePoint
from tests.support.tracking import load_face, synth_fapu0, synth_track

FP = FeaturePoint.parse
HEAD_MOTIONS = [(0.0, 0.0, 0.0), (15000.0, -20000.0, 9000.0), (-25000.0, 12000.0, -14000.0)]
SHIFTS = [[0.0, 0.0, 0.0], [12.0, -30.0, 25.0], [-40.0, 8.0, -15.0]]


# -- docs/TRACKING.md §5.5 -------------------------------------------------------------------


@pytest.mark.parametrize("method", METHODS)
def test_neutral_frame_gives_all_faps_zero(method: Method) -> None:
    track = synth_track(load_face(), [{}] * 3, HEAD_MOTIONS, SHIFTS)
    result = track_faps(track, neutral=0, method=method, fit="direct")
    assert not result.frames[0].values.any()
    assert result.frames[0].mask.sum() == len(result.summary.produced) > 40


@pytest.mark.parametrize("method", METHODS)
def test_rigid_motion_of_the_neutral_face_gives_no_translational_faps(method: Method) -> None:
    track = synth_track(load_face(), [{}] * 3, HEAD_MOTIONS, SHIFTS)
    result = track_faps(track, neutral=0, method=method, fit="direct")
    for frame, angles in zip(result.frames, HEAD_MOTIONS, strict=True):
        values = frame.values.astype(np.float64)
        head = values[[47, 48, 49]]
        values[[47, 48, 49]] = 0.0
        assert np.abs(values).max() < 1e-3
        np.testing.assert_allclose(head, angles, atol=0.5)


@pytest.mark.parametrize("k", [1, 7, -40, 300])
@pytest.mark.parametrize("method", METHODS)
def test_moving_8_3_by_k_mw_units_along_x_gives_fap_53_equal_k(k: int, method: Method) -> None:
    face = load_face()
    mw0 = synth_fapu0(face)[Fapu.MW]
    track = synth_track(face, [{}] * 3, HEAD_MOTIONS, SHIFTS)
    row = face.labels.index(FP("8.3"))
    # Move the marker by hand, along the face's +x as the head carries it in frame 2 (not via
    # FAP 53, so that the measurement is tested independently of the synthesiser).
    r = head_rotation(*(a * AU_RADIANS for a in HEAD_MOTIONS[2]))
    track.points[2, row] += r @ np.array([k * mw0 / 1024.0, 0.0, 0.0])
    result = track_faps(track, neutral=0, method=method, fit="direct")
    frame = rounded(result.frames)[2]
    assert frame.get(53) == k
    values = frame.values.copy()
    values[[fap_index(53), 47, 48, 49]] = 0.0
    assert not values.any()


def test_inner_lip_faps_copy_the_outer_lip_when_only_outer_markers_exist() -> None:
    face = load_face(outer_lip_only=True)
    track = synth_track(face, [{}, {52: -300.0, 53: 120.0}], HEAD_MOTIONS[:2], SHIFTS[:2])
    result = track_faps(track, neutral=0, fit="direct")
    assert result.summary.derived == INNER_FROM_OUTER
    frame = result.frames[1]
    assert frame.get(5) == pytest.approx(-300.0, abs=0.01)  # raise_b_midlip <- 52
    assert frame.get(6) == pytest.approx(120.0, abs=0.01)  # stretch_l_cornerlip <- 53
    assert frame.get(4) == pytest.approx(0.0, abs=0.01)


def test_inner_outer_pairs_share_unit_axis_and_sign() -> None:
    for inner, outer in INNER_FROM_OUTER.items():
        a, b = fap(inner), fap(outer)
        assert (a.fapu, a.axis, a.sign) == (b.fapu, b.axis, b.sign), (inner, outer)
        assert a.feature_point is not None
        assert b.feature_point is not None
        assert a.feature_point.group == 2
        assert b.feature_point.group == 8


def test_unidirectional_faps_are_clamped_at_zero() -> None:
    face = load_face()
    track = synth_track(face, [{}, {3: -200.0, 41: -50.0, 19: -80.0}], HEAD_MOTIONS[:2], SHIFTS[:2])
    frame = track_faps(track, neutral=0, fit="direct").frames[1]
    assert frame.get(3) == 0.0  # open_jaw cannot close past neutral
    assert frame.get(41) == 0.0
    assert frame.get(19) == pytest.approx(-80.0, abs=0.01)  # bidirectional: kept


# -- head rotation FAPs -----------------------------------------------------------------------


def test_head_rotation_composition_order_is_yaw_pitch_roll() -> None:
    p, y, r = 0.3, -0.4, 0.2
    rx = head_rotation(p, 0, 0)
    ry = head_rotation(0, y, 0)
    rz = head_rotation(0, 0, r)
    np.testing.assert_allclose(head_rotation(p, y, r), ry @ rx @ rz)
    assert not np.allclose(head_rotation(p, y, r), rx @ ry @ rz)


def test_head_rotation_signs_follow_the_fap_directions() -> None:
    gaze = np.array([0.0, 0.0, 1.0])
    assert (head_rotation(0.2, 0, 0) @ gaze)[1] < 0  # pitch +: looks down
    assert (head_rotation(0, 0.2, 0) @ gaze)[0] > 0  # yaw +: turns to the face's left (+x)
    top = np.array([0.0, 1.0, 0.0])
    assert (head_rotation(0, 0, 0.2) @ top)[0] < 0  # roll +: top of head to the face's right


@pytest.mark.parametrize("angles", [(0.1, 0.2, -0.3), (-0.35, -0.3, 0.25), (0.0, 1.2, 0.0)])
def test_head_angles_invert_head_rotation(angles: tuple[float, float, float]) -> None:
    np.testing.assert_allclose(head_angles(head_rotation(*angles)), angles, atol=1e-12)
    faps = head_faps(head_rotation(*angles))
    np.testing.assert_allclose([faps[48], faps[49], faps[50]], np.array(angles) / AU_RADIANS)


# -- FAPU and axes ------------------------------------------------------------------------------


def test_fapu_substitutes_are_reported() -> None:
    face = load_face(outer_lip_only=True)
    pts = {
        fp: p
        for fp, p in zip(face.labels, face.points, strict=True)
        if fp not in (FP("3.5"), FP("3.6"))
    }
    m = measure_fapu(pts)
    assert m.fapu0[Fapu.ES] == pytest.approx(64.0)  # eye-corner midpoints (18+46)/2 * 2
    assert m.fapu0[Fapu.MNS] == pytest.approx(31.0)  # 9.15 to the 8.1/8.2 midpoint (-76)
    assert any("pupils" in n for n in m.notes)
    assert any("2.2 not tracked" in n for n in m.notes)


def test_unmeasurable_fapu_drops_its_faps() -> None:
    face = load_face()
    keep = [i for i, fp in enumerate(face.labels) if fp.group != 3]  # no eyes: no IRISD, ES, ENS
    labels = tuple(face.labels[i] for i in keep)
    m = measure_fapu(dict(zip(labels, face.points[keep], strict=True)))
    assert Fapu.IRISD not in m.fapu0
    assert Fapu.ENS not in m.fapu0
    ex = FapExtractor(labels, face.points[keep], m.fapu0)
    assert 31 not in ex.produced  # eyebrows need ENS
    assert 31 in ex.skipped
    assert 53 in ex.produced


def test_face_axes_recover_a_lab_frame() -> None:
    face = load_face()
    lab = head_rotation(0.4, -1.1, 0.7)  # any orientation of the capture volume
    pts = {fp: lab @ p for fp, p in zip(face.labels, face.points, strict=True)}
    r0 = face_axes(pts, up=lab @ np.array([0.0, 1.0, 0.0]))
    np.testing.assert_allclose(r0, lab.T, atol=1e-12)
    tilted = face_axes(pts)  # inferred up leans back with the profile, +x is still exact
    np.testing.assert_allclose(tilted[0], lab.T[0], atol=1e-12)
    assert math.degrees(math.acos(float(tilted[1] @ lab[:, 1]))) < 15.0


def test_face_axes_need_a_left_right_pair() -> None:
    with pytest.raises(TrackingError, match="left-right"):
        face_axes({FP("8.1"): np.zeros(3), FP("3.1"): np.ones(3)})


def test_fp_displacements_is_the_inverse_of_the_extractor() -> None:
    face = load_face()
    fapu0 = synth_fapu0(face)
    values = {f.number: 10.0 + f.number for f in FAPS if f.motion.value == "translation"}
    disp = fp_displacements(values, fapu0)
    moved = face.points.copy()
    for i, fp in enumerate(face.labels):
        moved[i] += disp.get(fp, 0.0)
    ex = FapExtractor(face.labels, face.points, fapu0)
    got, mask = ex.extract(moved)
    for n in ex.measured:
        assert got[n - 1] == pytest.approx(values[n], abs=1e-9)
    assert mask.sum() == len(ex.produced)


# -- neutral frame choice -----------------------------------------------------------------------


def test_auto_neutral_is_the_closed_mouth_open_eyes_frame() -> None:
    face = load_face()
    faps: list[dict[int, float]] = (
        [{4: -200.0, 5: -300.0}] * 6  # mouth open
        + [{19: 300.0, 20: 300.0}] * 6  # eyes half closed, mouth closed
        + [{19: -50.0, 20: -50.0, 21: -20.0}] * 6  # eyes wide, mouth closed: the neutral
        + [{4: -40.0, 19: -80.0}] * 6  # eyes wider but the mouth open a bit
    )
    faps[8] = {19: -150.0, 20: -150.0}  # one mistracked frame with huge eyes: never chosen
    track = synth_track(face, faps, [(0, 0, 0)] * 24, [[0, 0, 0]] * 24)
    index, reason = choose_neutral(track)
    assert 12 <= index < 18
    assert "mouth" in reason
    assert "eyes" in reason


def test_auto_neutral_without_lips_or_eyes_takes_the_first_complete_frame() -> None:
    face = load_face()
    track = synth_track(face, [{}] * 4, [(0, 0, 0)] * 4, [[0, 0, 0]] * 4)
    keep = [i for i, fp in enumerate(track.labels) if fp.group in (4, 9)]
    track.labels = tuple(track.labels[i] for i in keep)
    track.points = track.points[:, keep]
    track.head[0, 0] = np.nan
    assert choose_neutral(track) == (
        1,
        "auto: first frame with a complete head (no lip or eyelid points)",
    )
