"""``facecast track video``: a file or a camera, through stand-ins for OpenCV and Face Mesh.

The real Face Mesh is exercised by tests/unit/client/tracking/test_video.py on a real clip;
here the camera and the mesh are replaced by a stand-in that plays the demo face's landmarks.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from client.tracking import facemesh, video
from client.tracking.facemesh import VideoInfo
from protocol.fapfile.reader import read_fap
from server.cli.main import main
from server.core.face import Face
from tests.support.demo_takes import demo_landmarks, expression_frames

FRAMES = expression_frames(6)


class _Stand:
    """OpenCV's capture and Face Mesh at once: frame i shows the demo face of FRAMES[i]."""

    landmarks = demo_landmarks(Face.demo(), FRAMES).astype(np.float32)

    def __init__(self, *args: object) -> None:
        self.i = 0

    def frames(self, capture: Any) -> Iterator[tuple[float, np.ndarray]]:
        for k in range(len(FRAMES)):
            yield k / 25.0, np.full((2, 2, 3), k, dtype=np.uint8)

    def landmarks_of(self, rgb: np.ndarray) -> np.ndarray:
        return np.asarray(self.landmarks[int(rgb[0, 0, 0])])


@pytest.fixture
def stand_in(monkeypatch: pytest.MonkeyPatch) -> None:
    stand = _Stand()
    info = VideoInfo(fps=25.0, width=10, height=10, frames=len(FRAMES))

    class Mesh:
        def __init__(self, *args: object) -> None:
            pass

        def landmarks(self, rgb: np.ndarray) -> np.ndarray:
            return stand.landmarks_of(rgb)

        def close(self) -> None:
            pass

        def __enter__(self) -> Mesh:
            return self

        def __exit__(self, *exc: object) -> None:
            pass

    class Capture:
        def release(self) -> None:
            pass

    for module in (video, facemesh):
        monkeypatch.setattr(module, "open_video", lambda source: (Capture(), info))
        monkeypatch.setattr(module, "video_frames", stand.frames)
        monkeypatch.setattr(module, "FaceMesh", Mesh)


def test_a_video_file_becomes_a_fap_file_and_its_landmarks(
    stand_in: None, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    clip = tmp_path / "take.mp4"
    clip.write_bytes(b"stand-in")
    out, npz = tmp_path / "take.fap", tmp_path / "take.npz"
    argv = ["track", "video", str(clip), "--out", str(out), "--npz", str(npz), "--neutral", "0"]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "6 frames, 6 with a face" in err
    assert "under the 'calibrated' semantics" in err
    fap = read_fap(out.read_text(), str(out), strict=True)
    assert len(fap.frames) == len(FRAMES)
    with np.load(npz) as data:
        np.testing.assert_allclose(data["timestamps"], np.arange(6) / 25.0)
    assert main(["track", "mediapipe", str(npz), "--out", "-", "--neutral", "0"]) == 0
    assert capsys.readouterr().out == out.read_text(encoding="utf-8")


def test_a_camera_is_tracked_live_into_a_fap_file(
    stand_in: None, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "camera.fap"
    assert main(["track", "video", "--camera", "0", "--out", str(out)]) == 0
    assert "wrote 6 frames" in capsys.readouterr().err
    frames = read_fap(out.read_text(), str(out), strict=True).frames
    assert len(frames) == len(FRAMES)
    assert not np.any(frames[0].values)  # the first face is the neutral one
    assert frames[3].values[2] > 0  # then the jaw opens


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["track", "video", "--out", "x.fap"], "needs the INPUT file"),
        (["track", "mediapipe", "--camera", "0", "--out", "x.fap"], "--camera N is for"),
        (["track", "mediapipe", "a.npz", "--npz", "b.npz", "--out", "x.fap"], "--npz keeps"),
        (["track", "video", "--camera", "0", "--fit", "direct", "--out", "x.fap"], "model fit"),
    ],
)
def test_bad_combinations_say_what_to_do(
    stand_in: None, argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 1
    assert message in capsys.readouterr().err
