"""Rigid head-motion estimators: Kabsch (default) and the paper's linear method."""

from __future__ import annotations

import math

import numpy as np
import pytest

from client.errors import TrackingError
from client.tracking.faps_from_points import head_rotation
from client.tracking.headmotion import (
    METHODS,
    DegenerateFrame,
    HeadTracker,
    Method,
    RigidPose,
    fit_kabsch,
    fit_linear,
    project_to_rotation,
    well_spread_triple,
)

MARKERS = np.array(
    [[0.0, 62.0, 12.0], [74.0, 32.0, -48.0], [-74.0, 32.0, -48.0], [0.0, 105.0, -45.0]]
)
R = head_rotation(0.2, -0.3, 0.15)
T = np.array([12.0, -7.0, 30.0])


def _moved(scale: float = 1.0) -> np.ndarray:
    return np.asarray(scale * MARKERS @ R.T + T)


@pytest.mark.parametrize("with_scale", [False, True])
def test_kabsch_recovers_pose(with_scale: bool) -> None:
    s = 1.3 if with_scale else 1.0
    pose = fit_kabsch(MARKERS, _moved(s), with_scale=with_scale)
    np.testing.assert_allclose(pose.rotation, R, atol=1e-12)
    np.testing.assert_allclose(pose.translation, T, atol=1e-10)
    assert pose.scale == pytest.approx(s)
    np.testing.assert_allclose(pose.undo(_moved(s)), MARKERS, atol=1e-10)


@pytest.mark.parametrize("with_scale", [False, True])
def test_linear_method_recovers_pose(with_scale: bool) -> None:
    s = 0.8 if with_scale else 1.0
    pose = fit_linear(MARKERS, _moved(s), with_scale=with_scale, triple=(0, 1, 2))
    np.testing.assert_allclose(pose.rotation, R, atol=1e-12)
    np.testing.assert_allclose(pose.apply(MARKERS), _moved(s), atol=1e-10)


def test_linear_method_is_translation_invariant() -> None:
    a = fit_linear(MARKERS, MARKERS @ R.T)
    b = fit_linear(MARKERS, MARKERS @ R.T + [500.0, -300.0, 40.0])
    np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-12)


def test_noisy_linear_estimate_is_projected_onto_a_rotation() -> None:
    rng = np.random.default_rng(3)
    noisy = _moved() + rng.normal(0, 0.5, MARKERS.shape)
    pose = fit_linear(MARKERS, noisy)
    np.testing.assert_allclose(pose.rotation @ pose.rotation.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(pose.rotation) == pytest.approx(1.0)
    angle = math.degrees(math.acos((np.trace(pose.rotation @ R.T) - 1) / 2))
    assert angle < 3.0


def test_projection_never_returns_a_reflection() -> None:
    reflection = np.diag([1.0, 1.0, -1.0]) @ R
    out = project_to_rotation(reflection)
    assert np.linalg.det(out) == pytest.approx(1.0)
    np.testing.assert_allclose(project_to_rotation(R * 1.01), R, atol=1e-12)


@pytest.mark.parametrize("method", METHODS)
def test_collinear_markers_are_rejected(method: Method) -> None:
    line = np.array([[0.0, 0, 0], [50.0, 0, 0], [100.0, 1.0, 0], [150.0, 0, 1.0]])  # < 5°
    tracker = HeadTracker(MARKERS, method=method)
    with pytest.raises(DegenerateFrame, match="collinear"):
        (fit_kabsch if method == "kabsch" else fit_linear)(line, line)
    squashed = MARKERS.copy()
    squashed[:, 1:] = squashed[:1, 1:]  # every marker on one line
    with pytest.raises(DegenerateFrame):
        tracker.solve(squashed)


def test_just_above_five_degrees_is_accepted() -> None:
    a = math.radians(5.5)
    tri = np.array([[0.0, 0, 0], [100.0, 0, 0], [100 * math.cos(a), 100 * math.sin(a), 0]])
    fit_linear(tri, tri @ R.T)  # no raise
    a = math.radians(4.5)
    tri[2] = [100 * math.cos(a), 100 * math.sin(a), 0]
    with pytest.raises(DegenerateFrame, match="sin 5"):
        fit_linear(tri, tri @ R.T)


@pytest.mark.parametrize("method", METHODS)
def test_tracker_uses_the_visible_markers_and_refuses_fewer_than_three(method: Method) -> None:
    tracker = HeadTracker(MARKERS, method=method)
    cur = _moved()
    cur[3] = np.nan
    np.testing.assert_allclose(tracker.solve(cur).rotation, R, atol=1e-12)
    cur[0] = np.nan
    with pytest.raises(DegenerateFrame, match="only 2 head markers"):
        tracker.solve(cur)


def test_tracker_refuses_a_neutral_frame_without_head_markers() -> None:
    bad = MARKERS.copy()
    bad[:2] = np.nan
    with pytest.raises(TrackingError, match="--neutral"):
        HeadTracker(bad)
    with pytest.raises(TrackingError, match="unknown head-motion method"):
        HeadTracker(MARKERS, method="icp")  # type: ignore[arg-type]


def test_well_spread_triple_avoids_nearly_coincident_markers() -> None:
    pts = np.vstack([MARKERS, MARKERS[0] + 0.5])
    i, j, k = well_spread_triple(pts)
    assert len({i, j, k}) == 3
    chosen = pts[[i, j, k]]
    area = np.linalg.norm(np.cross(chosen[1] - chosen[0], chosen[2] - chosen[0])) / 2
    assert area > 3000.0


def test_identity_pose_round_trip() -> None:
    pose = RigidPose.identity()
    np.testing.assert_array_equal(pose.apply(MARKERS), MARKERS)
    np.testing.assert_array_equal(pose.undo(MARKERS), MARKERS)
