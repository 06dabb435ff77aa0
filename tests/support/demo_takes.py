"""MediaPipe tracks with ground truth: the server's demo face deformed by known FAPs.

The demo face is MediaPipe's canonical face, whose vertex i is Face Mesh landmark i, so a
deformed demo face written the way MediaPipe writes landmarks *is* a MediaPipe track whose
FAPs are known exactly (under the semantics the face was deformed with).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from server.core.face import Face

SCALE = 10.0
"""Canonical cm per normalised image unit of the written track (a 10 × 10 "image")."""


def demo_landmarks(face: Face, frames: Sequence[dict[int, float]]) -> NDArray[np.float64]:
    """(F, 478, 3) normalised MediaPipe landmarks (x right, y down, z away from the camera) of
    the demo face deformed by each frame's FAPs: its 468 vertices, then the ten iris landmarks
    at its FDP's pupils (3.6: 468-472, 3.5: 473-477), so a tracker measures its FAPU exactly."""
    verts = np.array([face.neutral + face.deform(f) for f in frames], dtype=np.float64)
    pupils = [face.fdp.position(p, face.mesh.vertices) for p in ("3.6", "3.5")]
    assert all(p is not None for p in pupils), "the demo FDP places both pupils"
    irises = np.repeat(np.array(pupils, dtype=np.float64), 5, axis=0)
    verts = np.concatenate([verts, np.broadcast_to(irises, (len(verts), 10, 3))], axis=1)
    out: NDArray[np.float64] = verts * np.array([1.0, -1.0, -1.0]) / SCALE + np.array([0.5, 0.5, 0])
    return out


def write_demo_track(
    path: Path, face: Face, frames: Sequence[dict[int, float]], fps: float = 30.0
) -> Path:
    """Write the track of :func:`demo_landmarks` as a MediaPipe ``.npz`` (image 10 × 10)."""
    np.savez(path, landmarks=demo_landmarks(face, frames), fps=fps, width=10, height=10)
    return path


def expression_frames(count: int, seed: int = 0) -> list[dict[int, float]]:
    """``count`` frames of a moving face: jaw, lips, corners, lids and brows, each FAP on its
    own slow sine, the first frame neutral (all zero)."""
    rng = np.random.default_rng(seed)
    faps = {3: 300.0, 4: -80.0, 5: -150.0, 12: 90.0, 13: 90.0, 19: 400.0, 20: 400.0, 31: 150.0,
            32: 150.0, 53: 120.0, 54: 120.0, 52: -120.0, 59: 60.0, 60: 60.0}  # fmt: skip
    phase = {n: rng.uniform(0, 2 * np.pi) for n in faps}
    out: list[dict[int, float]] = [{}]
    for t in range(1, count):
        frame = {}
        for n, amp in faps.items():
            v = amp * 0.5 * (1 - np.cos(2 * np.pi * t / (7 + n % 5) + phase[n]))
            frame[n] = float(max(v, 0.0) if n == 3 else v)
        out.append(frame)
    return out
