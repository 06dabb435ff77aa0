"""Face detectors for the upload jobs' tests, named ``"module:qualname"`` as the server names
its own (:data:`server.loading.face_jobs.FACE_DETECTOR`)."""

from __future__ import annotations

from client.tracking.facemesh import INSTALL_HINT, FaceMesh, VisionUnavailable

NO_VISION = "tests.support.detectors:no_vision"


def no_vision() -> FaceMesh:
    """What a server without the vision extra meets: the import error with its install hint."""
    raise VisionUnavailable(
        f"mediapipe is not installed (No module named 'mediapipe'); {INSTALL_HINT}"
    )
