"""The tracker's model is the server's deformation of the demo face at its 468 vertices."""

from __future__ import annotations

import numpy as np
import pytest

from client.tracking.landmark_model import MODEL_FORMAT, landmark_model
from protocol.faps import NUM_FAPS
from server.bench.fidelity.track import STABLE_LANDMARKS
from server.core.demo import landmark_model as server_model
from server.core.face import Face

FRAMES = [{3: 400.0, 5: -200.0, 19: 500.0, 31: 120.0, 53: 90.0}, {4: -90.0, 41: 300.0, 61: 80.0}]


def test_the_shipped_model_is_what_the_server_builds_now() -> None:
    assert server_model.MODEL_PATH.read_text(encoding="utf-8") == server_model.model_text(), (
        "client/tracking/landmark_model.json is stale: run "
        ".venv/bin/python -m server.core.demo.landmark_model"
    )
    assert server_model.MODEL_FORMAT == MODEL_FORMAT
    assert server_model.STABLE == STABLE_LANDMARKS


@pytest.mark.parametrize("semantics", ["standard", "calibrated"])
def test_the_model_predicts_the_servers_deformation(semantics: str) -> None:
    face = Face.demo(semantics=semantics)
    model = landmark_model()
    basis = model.basis(face.semantics, face.fapu)
    for frame in FRAMES:
        values = np.zeros(NUM_FAPS)
        for n, v in frame.items():
            values[n - 1] = v
        predicted = np.einsum("van,n->va", basis, values)
        np.testing.assert_allclose(predicted, face.deform(frame)[:468], atol=2e-6)


def test_the_model_is_mirror_symmetric() -> None:
    model = landmark_model()
    mirror = model.mirror()
    np.testing.assert_array_equal(mirror[mirror], np.arange(model.vertex_count))
    reflected = model.neutral[mirror] * np.array([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(reflected, model.neutral, atol=1e-9)
    assert set(model.stable) == {int(v) for v in mirror[list(model.stable)]}
