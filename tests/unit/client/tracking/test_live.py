"""Live tracking: one frame at a time, the first face the neutral one."""

from __future__ import annotations

import numpy as np
import pytest

from client.tracking.live import LiveTracker
from client.tracking.model_pipeline import track_landmarks
from client.tracking.sources import mediapipe_track
from protocol.semantics import resolve_semantics
from server.core.face import Face
from tests.support.demo_takes import SCALE, demo_landmarks, expression_frames


@pytest.fixture(scope="module")
def landmarks() -> np.ndarray:
    return demo_landmarks(Face.demo(), [{49: 5000.0}, *expression_frames(8)[1:]])


def test_live_frames_equal_the_offline_fit_from_the_same_neutral(landmarks: np.ndarray) -> None:
    semantics = resolve_semantics("calibrated")
    live = LiveTracker(semantics, int(SCALE), int(SCALE))
    frames = [live.push(lm, i / 30.0) for i, lm in enumerate(landmarks)]
    assert live.neutral_frame == 0
    track = mediapipe_track(landmarks, 30.0, SCALE, SCALE, source="demo")
    offline, expected, _ = track_landmarks(track, 0, semantics)
    for frame, row in zip(frames, offline, strict=True):
        assert frame is not None
        np.testing.assert_array_equal(frame.mask, expected)
        np.testing.assert_allclose(frame.values, row, atol=0.05)


def test_nothing_is_sent_before_a_face_and_a_lost_face_holds(landmarks: np.ndarray) -> None:
    live = LiveTracker(resolve_semantics("standard"), int(SCALE), int(SCALE))
    assert live.push(None, 0.0) is None
    first = live.push(landmarks[0], 0.1)
    moved = live.push(landmarks[3], 0.2)
    held = live.push(None, 0.3)
    assert first is not None
    assert moved is not None
    assert held is not None
    assert live.neutral_frame == 1
    np.testing.assert_allclose(first.values[:47], 0.0, atol=1e-3)
    np.testing.assert_array_equal(held.values, moved.values)
    live.set_neutral()
    again = live.push(landmarks[3], 0.4)
    assert again is not None
    assert live.neutral_frame == 4
    np.testing.assert_allclose(again.values[:47], 0.0, atol=1e-3)


def test_smoothing_moves_part_of_the_way(landmarks: np.ndarray) -> None:
    raw = LiveTracker(resolve_semantics("calibrated"), int(SCALE), int(SCALE))
    smooth = LiveTracker(resolve_semantics("calibrated"), int(SCALE), int(SCALE), smoothing=0.1)
    for tracker in (raw, smooth):
        tracker.push(landmarks[1], 0.0)
    a = raw.push(landmarks[5], 0.1)
    b = smooth.push(landmarks[5], 0.1)
    assert a is not None
    assert b is not None
    np.testing.assert_allclose(b.values, a.values * (1 - np.exp(-1.0)), atol=1e-3)
