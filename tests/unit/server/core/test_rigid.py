"""Head rotation about the head pivot, eyeball rotations about their pivots, rigid parts."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from protocol.faps import Fapu
from protocol.rotations import axis_rotation
from server.core.face import Face
from server.core.rigid import compose, head_rotation
from tests.support.faces import synthetic_face


@pytest.fixture(scope="module")
def face() -> Face:
    return synthetic_face()


def test_rotation_directions_follow_mpeg4() -> None:
    front, top = np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
    vals = np.zeros(68)
    vals[47] = 10000  # head_pitch: positive looks down
    assert (head_rotation(vals) @ front)[1] < 0
    vals[:] = 0
    vals[48] = 10000  # head_yaw: positive turns to the face's own left (+x)
    assert (head_rotation(vals) @ front)[0] > 0
    vals[:] = 0
    vals[49] = 10000  # head_roll: positive tilts the top towards the face's right (-x)
    assert (head_rotation(vals) @ top)[0] < 0
    vals[:] = 0
    vals[22] = 10000  # yaw_l_eyeball: gaze to the left
    assert (compose((25, 23), vals) @ front)[0] > 0
    vals[:] = 0
    vals[24] = 10000  # pitch_l_eyeball: gaze down
    assert (compose((25, 23), vals) @ front)[1] < 0


def test_head_composition_is_yaw_pitch_roll() -> None:
    vals = np.zeros(68)
    vals[47], vals[48], vals[49] = 20000, -35000, 12000
    expected = axis_rotation(1, -0.35) @ axis_rotation(0, 0.2) @ axis_rotation(2, 0.12)
    np.testing.assert_allclose(head_rotation(vals), expected, atol=1e-12)
    assert np.allclose(axis_rotation(2, 0.3) @ axis_rotation(2, 0.3).T, np.eye(3))


def test_head_rotation_is_rigid_about_the_pivot(face: Face) -> None:
    d = face.deform({48: 15000, 49: -20000, 50: 8000})
    before = face.neutral.astype(np.float64) - face.head_pivot
    after = face.neutral + d - face.head_pivot
    np.testing.assert_allclose(
        np.linalg.norm(after, axis=1), np.linalg.norm(before, axis=1), rtol=1e-5
    )
    vals = np.zeros(68)
    vals[47], vals[48], vals[49] = 15000, -20000, 8000
    np.testing.assert_allclose(after, before @ head_rotation(vals).T, atol=1e-4)


def test_head_rotation_applies_after_local_deformation(face: Face) -> None:
    local = face.deform({3: 500, 31: 200})
    both = face.deform({3: 500, 31: 200, 49: 30000})
    vals = np.zeros(68)
    vals[48] = 30000
    r = head_rotation(vals)
    expected = (face.neutral + local - face.head_pivot) @ r.T + face.head_pivot - face.neutral
    np.testing.assert_allclose(both, expected, atol=1e-4)


def test_eyeballs_turn_about_their_pivots(face: Face) -> None:
    left, right = face.fdp.rigid_part("left_eye"), face.fdp.rigid_part("right_eye")
    assert left is not None
    assert right is not None
    d = face.deform({23: 20000})  # yaw_l_eyeball
    moved = np.flatnonzero(np.any(d != 0, axis=1))
    assert set(moved.tolist()) <= set(left.vertices.tolist())
    assert moved.size >= 4
    rel = face.neutral[left.vertices] - left.pivot
    np.testing.assert_allclose(
        np.linalg.norm(rel + d[left.vertices], axis=1), np.linalg.norm(rel, axis=1), rtol=1e-5
    )
    gaze = (face.neutral + d)[left.vertices[4]] - left.pivot  # the front vertex (+z)
    assert gaze[0] > 0  # turned to the face's left
    d = face.deform({26: 20000})  # pitch_r_eyeball: only the right eye, looking down
    assert set(np.flatnonzero(np.any(d != 0, axis=1)).tolist()) <= set(right.vertices.tolist())
    assert ((face.neutral + d)[right.vertices[4]] - right.pivot)[1] < 0


def test_eyeball_thrust_moves_along_z_by_es(face: Face) -> None:
    left = face.fdp.rigid_part("left_eye")
    assert left is not None
    d = face.deform({27: 512})
    np.testing.assert_allclose(
        d[left.vertices], np.tile([0, 0, 512 * face.fapu[Fapu.ES]], (6, 1)), atol=1e-6
    )


def test_thrust_then_yaw_turns_the_eyeball_about_its_moved_centre(face: Face) -> None:
    # A thrust-forward eyeball that also turns: its centre moves by exactly the thrust along
    # +z (the turn is about the moved centre), and the front vertex looks along R_eye @ +z.
    left = face.fdp.rigid_part("left_eye")
    assert left is not None
    thrust = np.array([0.0, 0.0, 400 * face.fapu[Fapu.ES]])
    d = face.deform({27: 400, 23: 30000, 25: -12000}).astype(np.float64)
    posed = face.neutral[left.vertices] + d[left.vertices]
    np.testing.assert_allclose(posed.mean(axis=0), left.pivot + thrust, atol=1e-5)
    vals = np.zeros(68)
    vals[22], vals[24] = 30000, -12000
    rel = face.neutral[left.vertices] - left.pivot
    np.testing.assert_allclose(
        posed - (left.pivot + thrust), rel @ compose((25, 23), vals).T, atol=1e-5
    )


def test_head_turn_carries_the_thrust_eyeball_in_its_socket(face: Face) -> None:
    # With the head turning too, the eyeball centre is where the head takes the thrust-moved
    # centre: the thrust ends up along the head's forward axis, the eye stays in its socket.
    left = face.fdp.rigid_part("left_eye")
    assert left is not None
    thrust = np.array([0.0, 0.0, 400 * face.fapu[Fapu.ES]])
    d = face.deform({27: 400, 23: 30000, 48: 9000, 49: -15000}).astype(np.float64)
    vals = np.zeros(68)
    vals[47], vals[48] = 9000, -15000
    r_head = head_rotation(vals)
    centre = (face.neutral[left.vertices] + d[left.vertices]).mean(axis=0)
    socket = face.head_pivot + r_head @ (left.pivot - face.head_pivot)
    np.testing.assert_allclose(centre, socket + r_head @ thrust, atol=1e-5)


def test_eyes_and_teeth_are_not_skin(face: Face) -> None:
    left = face.fdp.rigid_part("left_eye")
    teeth = face.fdp.rigid_part("lower_teeth")
    assert left is not None
    assert teeth is not None
    d = face.deform({31: 500, 33: 500, 35: 500, 55: 300})  # skin FPs only
    assert np.any(d)
    assert not np.any(d[left.vertices])
    jaw = face.deform({3: 400})
    chin = jaw[face.feature_point_vertex("2.1")]
    assert chin[1] < 0
    np.testing.assert_allclose(jaw[teeth.vertices], np.tile(chin, (6, 1)), atol=1e-7)


def test_missing_eyes_are_said_once_at_debug_level_only(caplog: pytest.LogCaptureFixture) -> None:
    # A face without eyeballs is often so by design (the demo face): no warning on every
    # start; `fdp check` reports the missing eye parts.
    face = synthetic_face(eyes=False)
    with caplog.at_level(logging.DEBUG, logger="server.core.rigid"):
        for _ in range(3):
            assert not np.any(face.deform({23: 10000, 26: -5000}))
    said = [r for r in caplog.records if "eyeball" in r.getMessage()]
    assert len(said) == 1
    assert said[0].levelno == logging.DEBUG
    assert face.id in said[0].getMessage()
