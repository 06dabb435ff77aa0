"""The frame relayed to compact viewers skips re-validation: it must still be a valid frame.

``compact_frame`` builds its result with the trusted constructor, so these tests hold it to
what the validating constructor (and the wire codec) would demand, on real animation frames.
"""

from __future__ import annotations

import numpy as np
import pytest

from protocol.faps import FAPS
from protocol.frame import FapFrame, Viseme
from protocol.messages import FapMessage, decode, encode
from server.face import Face
from server.hub import compact_frame


class _Faces:
    def __init__(self, face: Face) -> None:
        self.face = face

    def ready_face(self, face_id: str) -> Face | None:
        return self.face if face_id == "demo" else None


@pytest.fixture(scope="module")
def faces() -> _Faces:
    return _Faces(Face.demo())


def _frames() -> list[FapFrame]:
    rng = np.random.default_rng(7)
    out = []
    for n in range(1, 41):
        values = {f.number: float(rng.uniform(-300, 300)) for f in FAPS[2:] if rng.random() < 0.5}
        viseme = Viseme(int(rng.integers(0, 15)), int(rng.integers(0, 15)), int(rng.integers(64)))
        out.append(FapFrame.from_mapping(values, number=n, viseme=viseme if n % 2 else None))
    return out


def test_compact_frames_pass_the_validating_constructor_and_the_wire(faces: _Faces) -> None:
    unidirectional = np.array([f.unidirectional for f in FAPS])
    for frame in _frames():
        got = compact_frame(faces, "demo", frame)
        again = FapFrame(got.values, got.mask, None, None, got.number, got.timestamp)
        np.testing.assert_array_equal(again.values, got.values)
        assert got.values.dtype == np.float32
        assert got.values.flags.c_contiguous
        assert got.viseme is None
        assert got.expression is None
        assert not got.mask[:2].any()
        assert not got.values[:2].any()
        assert (got.values[unidirectional] >= 0).all()
        # the folded viseme is in the low-level values, as the server deforms with it
        folded = faces.face.fap_values(frame)
        np.maximum(folded, 0.0, out=folded, where=unidirectional)
        folded[:2] = 0.0
        np.testing.assert_array_equal(got.values, folded)
        back = decode(encode(FapMessage.from_checked(got)))
        assert isinstance(back, FapMessage)
        np.testing.assert_array_equal(back.frame.values[back.frame.mask], got.values[got.mask])


def test_a_face_without_folding_relays_the_frame_itself(faces: _Faces) -> None:
    frame = _frames()[0]
    assert compact_frame(faces, "missing", frame) is frame
