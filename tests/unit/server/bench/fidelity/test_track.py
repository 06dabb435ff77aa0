"""Tracks for bench fidelity: Umeyama alignment, the tracker's neutral frame, jitter, unusable
files."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from server.bench.fidelity.track import (
    Track,
    aligned_displacements,
    choose_neutral,
    load_mediapipe_track,
    similarity_transform,
    tracking_jitter,
)
from server.errors import BenchError


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.asarray(np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx)


def test_umeyama_recovers_a_known_similarity() -> None:
    rng = np.random.default_rng(0)
    source = rng.normal(size=(30, 3))
    rot = _rotation(np.array([0.3, -1.0, 0.5]), 0.7)
    target = 2.5 * source @ rot.T + np.array([1.0, -2.0, 3.0])
    s, r, t = similarity_transform(source, target)
    assert s == pytest.approx(2.5)
    np.testing.assert_allclose(r, rot, atol=1e-12)
    np.testing.assert_allclose(t, [1.0, -2.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(s * source @ r.T + t, target, atol=1e-12)


def test_umeyama_never_returns_a_reflection() -> None:
    rng = np.random.default_rng(1)
    source = rng.normal(size=(20, 3))
    mirrored = source * [-1.0, 1.0, 1.0]
    _, r, _ = similarity_transform(source, mirrored)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_tracking_jitter_measures_noise_not_motion() -> None:
    rng = np.random.default_rng(5)
    frames = np.linspace(0, 1, 60)[:, None, None] * np.ones((60, 468, 3))  # slow drift
    noisy = frames + rng.normal(scale=0.01, size=frames.shape)
    jitter = tracking_jitter(noisy)
    # E|n - mean of 5| for 3-D Gaussian noise sigma: ~1.6 sigma * sqrt(4/5)
    assert 0.01 < jitter["all"] < 0.02
    assert tracking_jitter(frames)["all"] < 1e-9


def test_real_track_neutral_is_the_trackers_choice(realdata: Path) -> None:
    track = load_mediapipe_track(realdata / "tracks" / "single_face_mediapipe478.npz")
    # Frame 0 of the py-feat clip is mistracked; the live tracker's rule picks frame 8.
    assert choose_neutral(track) == 8


def _npz(path: Path, **arrays: Any) -> Path:
    np.savez(path, **arrays)
    return path


def test_unusable_track_files_get_one_clear_error(tmp_path: Path) -> None:
    from server.cli.main import main

    csv = tmp_path / "openface.csv"
    csv.write_text("frame, confidence, success, x_0\n1, 0.98, 1, 301.2\n", "utf-8")
    other = tmp_path / "motion.c3d"
    other.write_bytes(b"\x02\x50" + bytes(510))
    thin = _npz(
        tmp_path / "thin.npz", landmarks=np.zeros((4, 68, 3)), width=640, height=480, fps=30
    )
    unnamed = _npz(tmp_path / "unnamed.npz", points=np.zeros((4, 468, 3)))
    cases = [
        (csv, "does not cover the demo face's vertices"),
        (other, "not an .npz archive"),
        (thin, r"landmarks must be frames x 468\+ x 3, got \(4, 68, 3\)"),
        (unnamed, "landmarks is not a file in the archive"),
    ]
    for path, reason in cases:
        with pytest.raises(BenchError, match=reason) as caught:
            load_mediapipe_track(path)
        assert str(path) in str(caught.value)
        assert "MediaPipe FaceMesh track" in str(caught.value)  # says what would work
    # on the command line: one line on stderr and exit code 1, not a traceback
    assert main(["bench", "fidelity", "--track", str(csv)]) == 1


def test_a_neutral_frame_outside_the_track_is_refused() -> None:
    track = Track(np.zeros((3, 468, 3)), np.array([True, False, True]), 30.0, "t.npz")
    canonical = np.random.default_rng(2).normal(size=(468, 3))
    with pytest.raises(BenchError, match=r"--neutral 7 is outside the track's frames 0\.\.2"):
        aligned_displacements(track, canonical, 7)
    with pytest.raises(BenchError, match=r"frame 1 of t\.npz has no face"):
        aligned_displacements(track, canonical, 1)
