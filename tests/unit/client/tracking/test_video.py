"""Video in: Face Mesh over every frame, at the container's own timestamps."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from client.tracking import video as video_module
from client.tracking.facemesh import VideoInfo
from client.tracking.sources import read_mediapipe
from client.tracking.video import VideoLandmarks, track_video
from tests.support.takes import take_video


def test_video_settings_reproduce_mediapipes_own_track_of_py_feats_clip(realdata: Path) -> None:
    """py-feat 2.1.5's single_face.mp4 (fetched from PyPI) through VIDEO_SETTINGS gives the
    shared MediaPipe track exactly: the same landmarks to the last bit."""
    pytest.importorskip("mediapipe")
    clip = take_video("single_face")
    got = track_video(clip)
    with np.load(realdata / "tracks" / "single_face_mediapipe478.npz") as shared:
        expected = shared["landmarks"]
        assert got.fps == pytest.approx(float(shared["fps"]))
        assert (got.width, got.height) == (int(shared["width"]), int(shared["height"]))
    assert got.landmarks.dtype == np.float32
    assert float(np.nanmax(np.abs(got.landmarks - expected))) == 0.0
    assert np.array_equal(got.landmarks, expected, equal_nan=True)
    np.testing.assert_allclose(got.timestamps, np.arange(72) / 30.0, atol=1e-6)


class _Capture:
    """A capture of three frames at uneven times (a variable-frame-rate file)."""

    def release(self) -> None:
        pass


class _Mesh:
    def __init__(self, *args: object) -> None:
        self.calls = 0

    def landmarks(self, rgb: Any) -> np.ndarray | None:
        self.calls += 1
        return None if self.calls == 2 else np.full((478, 3), 0.5, dtype=np.float32)

    def __enter__(self) -> _Mesh:
        return self

    def __exit__(self, *exc: object) -> None:
        pass


STAMPS = (0.0, 0.040, 0.095)


def _frames(capture: Any) -> Iterator[tuple[float, np.ndarray]]:
    for t in STAMPS:
        yield t, np.zeros((4, 4, 3), dtype=np.uint8)


def test_frames_keep_the_containers_timestamps(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    clip = tmp_path / "vfr.mp4"
    clip.write_bytes(b"stub")
    info = VideoInfo(fps=25.0, width=640, height=480, frames=3)
    monkeypatch.setattr(video_module, "open_video", lambda source: (_Capture(), info))
    monkeypatch.setattr(video_module, "video_frames", _frames)
    monkeypatch.setattr(video_module, "FaceMesh", _Mesh)
    done: list[tuple[int, int]] = []
    got = track_video(clip, progress=lambda d, t: done.append((d, t)))
    np.testing.assert_array_equal(got.timestamps, STAMPS)
    assert got.faces == 2
    assert np.isnan(got.landmarks[1]).all()
    assert done[-1] == (3, 3)
    track = got.track()
    np.testing.assert_array_equal(track.times, STAMPS)
    out = tmp_path / "vfr.npz"
    got.save(out)
    back = read_mediapipe(out)
    np.testing.assert_array_equal(back.times, STAMPS)
    assert back.landmarks is not None
    assert back.landmarks.shape == (3, 478, 3)


def test_a_missing_video_is_refused(tmp_path: Path) -> None:
    from client.errors import TrackingError

    with pytest.raises(TrackingError, match="no such video"):
        track_video(tmp_path / "nope.mp4")


def test_landmarks_count_the_frames_with_a_face() -> None:
    lm = np.full((4, 478, 3), 0.5, dtype=np.float32)
    lm[2] = np.nan
    vl = VideoLandmarks(lm, np.arange(4) / 30.0, 30.0, 10, 10, "x")
    assert vl.faces == 3
