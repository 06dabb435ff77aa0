"""The face detector the fdp auto tests tag with: MediaPipe Face Mesh on images (skipped, with
the reason, without the vision extra)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest


@pytest.fixture(scope="module")
def detect() -> Iterator[Callable[[Any], Any]]:
    facemesh = pytest.importorskip("client.tracking.facemesh")
    try:
        graph = facemesh.FaceMesh(facemesh.IMAGE_SETTINGS)
    except facemesh.VisionUnavailable as exc:
        pytest.skip(str(exc))
    with graph:
        yield graph.landmarks
