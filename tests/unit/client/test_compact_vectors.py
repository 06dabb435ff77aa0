"""Golden vectors of compact mode under the calibrated semantics: the demo face's operator as
the server sends it, a few FAP frames, and the deltas the server itself computes.

``tests/vectors/compact/demo_calibrated.{msgpack,json}``: the Python viewer
(:class:`client.compact.CompactDeformer`) here and the page's (``client/web/src/compact.js``,
``client/web/test/compact_vectors.test.js``) must reproduce the deltas to float rounding, so a
semantics folded into the operator plays the same on every path. This test also keeps the files
fresh; regenerate after a deliberate change with::

    FACECAST_WRITE_VECTORS=1 .venv/bin/python -m pytest -q tests/unit/client/test_compact_vectors.py
"""

from __future__ import annotations

import base64
import json
import os
from typing import Any, cast

import numpy as np
import pytest

from client.compact import CompactDeformer
from protocol.compact_operator import CompactOperator
from protocol.frame import FapFrame
from protocol.wire import decode
from server.core.face import Face
from server.loading.registry import operator_bytes
from tests.support.paths import ROOT

FOLDER = ROOT / "tests" / "vectors" / "compact"
OPERATOR = FOLDER / "demo_calibrated.msgpack"
FRAMES_FILE = FOLDER / "demo_calibrated.json"
FRAMES: list[dict[int, float]] = [
    {3: 400.0, 5: -150.0, 12: 80.0, 13: 80.0, 19: 600.0, 20: 600.0},
    {4: -90.0, 31: 200.0, 32: 200.0, 53: 120.0, 54: 120.0, 41: 300.0, 42: 300.0},
    {3: 250.0, 52: -200.0, 61: 60.0, 48: 9000.0, 49: -15000.0, 50: 4000.0},
]
TOLERANCE = 2e-5
"""Mesh units (cm): float32 rounding of sums of a few dozen terms of a few cm."""


def _f32(values: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(values, dtype="<f4").tobytes()).decode("ascii")


def _build() -> tuple[bytes, dict[str, Any]]:
    face = Face.demo()
    deltas = [face.deform(f) for f in FRAMES]
    return operator_bytes(cast(Any, face)), {
        "format": "facecast-compact-vectors/1",
        "face": "demo",
        "semantics": face.semantics.name,
        "vertices": face.vertex_count,
        "neutral_f32": _f32(face.neutral),
        "frames": [{str(n): v for n, v in f.items()} for f in FRAMES],
        "deltas_f32": [_f32(d) for d in deltas],
        "tolerance": TOLERANCE,
    }


def _decode(text: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(text), dtype="<f4").reshape(-1, 3)


def test_the_vectors_are_what_the_server_sends_and_computes() -> None:
    operator, frames = _build()
    if os.environ.get("FACECAST_WRITE_VECTORS") == "1":
        FOLDER.mkdir(parents=True, exist_ok=True)
        OPERATOR.write_bytes(operator)
        FRAMES_FILE.write_text(json.dumps(frames, separators=(",", ":")) + "\n", encoding="utf-8")
    assert OPERATOR.read_bytes() == operator, "stale: regenerate (see the module doc)"
    stored = json.loads(FRAMES_FILE.read_text(encoding="utf-8"))
    assert stored["semantics"] == "calibrated"
    for got, want in zip(stored["deltas_f32"], frames["deltas_f32"], strict=True):
        np.testing.assert_allclose(_decode(got), _decode(want), atol=1e-7)


@pytest.mark.parametrize("k", range(len(FRAMES)))
def test_the_python_viewer_plays_the_calibrated_operator_as_the_server(k: int) -> None:
    message = decode(OPERATOR.read_bytes())
    assert isinstance(message, CompactOperator)
    stored = json.loads(FRAMES_FILE.read_text(encoding="utf-8"))
    deformer = CompactDeformer(message, _decode(stored["neutral_f32"]))
    frame = FapFrame.from_mapping({int(n): v for n, v in stored["frames"][k].items()})
    got = deformer.deform(frame)
    np.testing.assert_allclose(got, _decode(stored["deltas_f32"][k]), atol=TOLERANCE)
