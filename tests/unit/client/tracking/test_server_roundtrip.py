"""FAPs -> the server's deformer (demo face) -> landmarks -> tracker -> the same FAPs.

The demo face is the MediaPipe canonical mesh, whose vertex i is Face Mesh landmark i, so a
deformed demo face *is* a MediaPipe track with ground truth. This pins the two ends of the
system to the same conventions: FP map, FAPU definitions, axis signs, and the head rotation
order (R_yaw @ R_pitch @ R_roll on both sides).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from client.tracking.headmotion import METHODS, Method
from client.tracking.pipeline import track_faps
from client.tracking.sources import read_mediapipe

FRAMES: list[dict[int, float]] = [
    {},
    {
        3: 250.0,
        5: -120.0,
        52: -150.0,
        19: 300.0,
        20: 300.0,
        53: 80.0,
        54: 80.0,
        48: 6000.0,
        49: -9000.0,
        50: 4000.0,
    },
    {4: -60.0, 51: -80.0, 21: 100.0, 22: 100.0, 12: 40.0, 59: 40.0, 49: 15000.0},
]


@pytest.mark.parametrize("method", METHODS)
def test_server_deformed_demo_face_tracks_back_to_its_faps(tmp_path: Path, method: Method) -> None:
    face_module = pytest.importorskip("server.core.face")
    face = face_module.Face.demo(semantics="standard")
    verts = np.array([face.neutral + face.deform(f) for f in FRAMES], dtype=np.float64)
    # as MediaPipe writes it: x right, y down, z away from the camera, normalised by width
    path = tmp_path / "demo.npz"
    np.savez(path, landmarks=verts * [1, -1, -1] / 10.0, fps=30.0, width=10, height=10)
    result = track_faps(read_mediapipe(path), neutral=0, method=method, fit="direct")
    for unit in ("IRISD", "MNS", "MW"):  # same definitions on the same points
        mine = {u.value: v for u, v in result.summary.fapu0.items()}[unit]
        server = {u.value: v for u, v in face.fapu.items()}[unit] * 1024
        assert mine == pytest.approx(server, rel=1e-5)
    for known, frame in zip(FRAMES, result.frames, strict=True):
        for n in result.summary.produced:
            assert frame.get(n) == pytest.approx(known.get(n, 0.0), abs=0.5), n
