"""Eyeball FAPs 23-26 from tracked irises: angle maths, signs, closed eyes, who gets them."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from client.tracking.faps_from_points import (
    EYE_RADIUS_PER_WIDTH,
    EYES,
    gaze_angles,
    gaze_direction,
    gaze_from_offset,
)
from client.tracking.pipeline import track_faps
from client.tracking.sources import Track, read_mediapipe
from protocol.faps import AU_RADIANS, fap_index
from protocol.feature_points import FeaturePoint
from tests.support.tracking import load_face, synth_track

FP = FeaturePoint.parse
ANGLE = st.floats(min_value=-1.2, max_value=1.2, allow_nan=False)


@given(yaw=ANGLE, pitch=ANGLE, right=st.booleans())
def test_gaze_angles_invert_gaze_direction(yaw: float, pitch: float, right: bool) -> None:
    eye = EYES[int(right)]
    d = gaze_direction(yaw, pitch, eye)
    assert np.linalg.norm(d) == pytest.approx(1.0)
    got = gaze_angles(d, eye)
    assert got == pytest.approx((yaw, pitch), abs=1e-9)


def test_gaze_signs_follow_the_fap_directions() -> None:
    for eye in EYES:
        assert gaze_direction(0.2, 0.0, eye)[0] > 0  # yaw +: towards the face's left (+x)
        assert gaze_direction(0.0, 0.2, eye)[1] < 0  # pitch +: looks down


def test_iris_shift_gives_the_angle_on_the_eyeball() -> None:
    yaw, pitch = gaze_from_offset(np.array([math.sin(0.3), 0.0]))
    assert (yaw, pitch) == pytest.approx((0.3, 0.0))
    yaw, pitch = gaze_from_offset(np.array([0.0, -math.sin(0.2)]))  # iris lower: looks down
    assert (yaw, pitch) == pytest.approx((0.0, 0.2))
    # a mistracked iris beyond the eyeball's rim is clipped to a sideways gaze, not NaN
    yaw, pitch = gaze_from_offset(np.array([3.0, 0.0]))
    assert (yaw, pitch) == pytest.approx((math.pi / 2, 0.0))


def _eye_rows(track: Track) -> dict[FeaturePoint, int]:
    return {fp: i for i, fp in enumerate(track.labels)}


def _gaze_track(yaw: float, pitch: float) -> Track:
    """Three frames of the synthetic face: neutral, both irises turned, eyes shut."""
    face = load_face()
    track = replace(synth_track(face, [{}] * 3, [(0.0, 0.0, 0.0)] * 3, [[0, 0, 0]] * 3), gaze=True)
    rows = _eye_rows(track)
    points = track.points.copy()
    for eye in EYES:
        a, b = (face.points[rows[c]] for c in eye.corners)
        radius = EYE_RADIUS_PER_WIDTH * float(np.linalg.norm((a - b)[:2]))
        shift = gaze_direction(yaw, pitch, eye)[:2] * radius
        points[1:, rows[eye.pupil], :2] += shift
        top, bottom = rows[eye.lids[0]], rows[eye.lids[1]]
        points[2, top, 1] = points[2, bottom, 1] + 0.1  # lids together
    return replace(track, points=points)


@pytest.mark.parametrize(("yaw", "pitch"), [(0.25, 0.0), (-0.15, 0.1), (0.05, -0.2)])
def test_turned_irises_give_eyeball_faps_and_a_closed_eye_holds_them(
    yaw: float, pitch: float
) -> None:
    result = track_faps(_gaze_track(yaw, pitch), neutral=0)
    assert {23, 24, 25, 26} <= set(result.summary.produced)
    idx = [fap_index(n) for n in (23, 24, 25, 26)]
    np.testing.assert_array_equal(result.frames[0].values[idx], 0.0)
    turned = result.frames[1].values[idx].astype(np.float64) * AU_RADIANS
    np.testing.assert_allclose(turned, [yaw, yaw, pitch, pitch], atol=2e-3)
    # the shut eye's iris is the tracker's guess: its gaze is held, not re-measured
    np.testing.assert_array_equal(result.frames[2].values[idx], result.frames[1].values[idx])


def test_pupils_that_do_not_follow_the_gaze_give_no_eyeball_faps() -> None:
    track = replace(_gaze_track(0.25, 0.0), gaze=False)
    result = track_faps(track, neutral=0)
    assert not {23, 24, 25, 26} & set(result.summary.produced)


def test_mediapipe_iris_track_measures_gaze(realdata: Path, tmp_path: Path) -> None:
    src = realdata / "tracks" / "single_face_mediapipe478.npz"
    track = read_mediapipe(src)
    assert track.gaze  # the shipped map reads 3.5/3.6 from the iris landmarks 473/468
    result = track_faps(track)
    values = np.array([f.values[[fap_index(n) for n in (23, 24)]] for f in result.frames])
    # a person talking to a camera: a few degrees at most, both eyes mostly the same way
    # (MediaPipe's irises jitter by a degree or two, so frame by frame they often disagree)
    assert np.abs(values).max() * AU_RADIANS < math.radians(15)
    assert np.sign(np.median(values[:, 0])) == np.sign(np.median(values[:, 1])) != 0
    # this take blinks: the shut frames hold the gaze exactly
    held = np.all(values[1:] == values[:-1], axis=1)
    assert 1 <= held.sum() < len(values) // 4

    # the 468-landmark form (no refined irises) has no pupils to turn
    with np.load(src, allow_pickle=False) as data:
        fields = {k: data[k] for k in data.files}
    fields["landmarks"] = fields["landmarks"][:, :468]
    plain = tmp_path / "plain.npz"
    np.savez(plain, **fields)
    assert not read_mediapipe(plain).gaze
