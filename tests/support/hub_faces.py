"""Fake faces for the hub's tests: small ones deformed on the loop, slow large ones deformed
in the hub's threads, and the registry lookup the hub asks for them."""

from __future__ import annotations

import threading
import time

import numpy as np
from numpy.typing import NDArray

from protocol.frame import FapFrame


class SmallFace:
    """Three vertices, deformed on the loop."""

    vertex_count = 3
    bbox_diagonal = 1.0

    def deform_into(self, frame: FapFrame, out: NDArray[np.float32]) -> object:
        out[:] = 0.0
        out[:, 0] = frame.values[2] * 1e-3
        return out


class BrokenFace(SmallFace):
    """Deforms to infinity, as a face with absurd FDP values did (the codec refuses it)."""

    def deform_into(self, frame: FapFrame, out: NDArray[np.float32]) -> object:
        out[:] = np.inf
        return out


class SlowLargeFace(SmallFace):
    """Large enough for the hub's threads, and slow: each deformation takes ``seconds``."""

    vertex_count = 50

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.rendered: list[int] = []
        self.release = threading.Event()

    def deform_into(self, frame: FapFrame, out: NDArray[np.float32]) -> object:
        self.release.wait(self.seconds)
        self.rendered.append(frame.number)
        out[:] = 0.0
        return out


class Faces:
    def __init__(self, **faces: SmallFace) -> None:
        self.faces = faces
        self.failed: dict[str, str] = {}

    def ready_face(self, face_id: str) -> SmallFace | None:
        return None if face_id in self.failed else self.faces.get(face_id)

    def face_failed(self, face_id: str, error: str) -> None:
        self.failed[face_id] = error

    def failure(self, face_id: str) -> str | None:
        return self.failed.get(face_id)


def fap(number: int) -> FapFrame:
    return FapFrame.from_mapping({3: float(number)}, number=number, timestamp=time.time())
