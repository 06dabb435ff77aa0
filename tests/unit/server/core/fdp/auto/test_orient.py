"""The orientation search's frames and the relief checks against upside-down readings."""

from __future__ import annotations

import numpy as np

from server.core.fdp.auto.orient import (
    angle_between,
    axis_rotations,
    face_frame,
    snapped_frame,
)


def test_the_24_axis_rotations_are_distinct_proper_rotations_with_identity_first() -> None:
    rotations = axis_rotations()
    assert len(rotations) == 24
    assert np.allclose(rotations[0], np.eye(3))
    for r in rotations:
        assert np.allclose(r @ r.T, np.eye(3))
        assert np.isclose(np.linalg.det(r), 1.0)
    for i, a in enumerate(rotations):
        for b in rotations[i + 1 :]:
            assert angle_between(a, b) > 80


def test_the_face_frame_of_the_demo_face_is_its_own_axes() -> None:
    from server.core.demo.face import demo_mesh

    mesh = demo_mesh()
    points = np.zeros((478, 3))
    points[:468] = mesh.vertices
    frame = face_frame(points)
    assert frame is not None
    snapped, did = snapped_frame(frame)
    assert did
    assert np.allclose(snapped, np.eye(3))
    assert frame[0][0] > 0.99  # +x is the face's left


def test_a_face_turned_on_its_side_snaps_to_the_turned_axes() -> None:
    from protocol.rotations import axis_rotation
    from server.core.demo.face import demo_mesh

    turn = axis_rotation(1, np.radians(90))
    points = np.zeros((478, 3))
    points[:468] = demo_mesh().vertices @ turn.T
    frame = face_frame(points)
    assert frame is not None
    snapped, _ = snapped_frame(frame)
    assert np.allclose(snapped[2], [1, 0, 0])  # the face looks along +x now
