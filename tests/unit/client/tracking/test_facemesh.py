"""MediaPipe's start-up notes are held back; everything else written meanwhile gets through."""

from __future__ import annotations

import os

import numpy as np
import pytest

from client.tracking.facemesh import STARTUP_NOTES, StartupNotesHeldBack


def test_startup_notes_are_dropped_and_the_rest_passed_on_in_order(
    capfd: pytest.CaptureFixture[str],
) -> None:
    held = StartupNotesHeldBack()
    try:
        _write_while_held(capfd)
    finally:
        held.release()
    assert capfd.readouterr().err == "E0000 graph.cc:1] a real error\nprogress 1/2\n"
    held.release()  # a second release changes nothing
    os.write(2, b"after\n")
    assert capfd.readouterr().err == "after\n"


def _write_while_held(capfd: pytest.CaptureFixture[str]) -> None:
    os.write(2, b"INFO: Created TensorFlow Lite XNNPACK delegate for CPU.\n")
    os.write(2, b"E0000 graph.cc:1] a real error\n")
    os.write(2, b"progress 1/2\n")
    os.write(2, b"W0000 inference_feedback_manager.cc:114] Feedback manager requires ...\n")
    assert capfd.readouterr().err == ""  # nothing passes while the descriptor is caught


def test_every_note_held_back_is_one_mediapipe_prints() -> None:
    assert all(note and "\n" not in note for note in STARTUP_NOTES)


def test_face_mesh_starts_without_notes(capfd: pytest.CaptureFixture[str]) -> None:
    from client.tracking.facemesh import IMAGE_SETTINGS, FaceMesh, VisionUnavailable

    try:
        mesh = FaceMesh(IMAGE_SETTINGS)
    except VisionUnavailable as exc:
        pytest.skip(str(exc))
    with mesh:
        assert mesh.landmarks(np.zeros((64, 64, 3), np.uint8)) is None
    err = capfd.readouterr().err
    assert not any(note in err for note in STARTUP_NOTES), err


def test_a_second_holder_while_one_holds_holds_nothing(capfd: pytest.CaptureFixture[str]) -> None:
    first = StartupNotesHeldBack()
    second = StartupNotesHeldBack()
    try:
        os.write(2, b"E0000 said while both exist\n")
        second.release()  # restores nothing: the first still holds the descriptor
        assert capfd.readouterr().err == ""
    finally:
        first.release()
    assert capfd.readouterr().err == "E0000 said while both exist\n"
    third = StartupNotesHeldBack()  # the descriptor is free again
    os.write(2, b"W0000 inference_feedback_manager.cc:114] ...\n")
    third.release()
    assert capfd.readouterr().err == ""
