"""The compact operator message: every shape, index and rigid-part field is checked."""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np
import pytest

from protocol.compact_operator import CompactOperator, RigidPivot
from protocol.errors import WireError
from protocol.wire import decode, encode, to_wire


def pack(obj: object) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def test_operator_validation() -> None:
    indices = np.zeros((3, 2), np.uint8)
    weights = np.ones((3, 2), np.float32)
    a = np.zeros((6, 68), np.float32)
    op = CompactOperator(3, 2, indices, weights, a)
    assert op.width == 2
    assert not op.weights.flags.writeable
    per_axis = CompactOperator(3, 2, indices, np.ones((3, 2, 3), np.float32), a)
    assert decode(encode(per_axis)) == per_axis
    with pytest.raises(WireError, match="index 2 >= K"):
        CompactOperator(3, 2, indices + 2, weights, a)
    with pytest.raises(WireError, match="weights shape"):
        CompactOperator(3, 2, indices, np.ones((3, 3), np.float32), a)
    with pytest.raises(WireError, match="NaN"):
        CompactOperator(3, 2, indices, np.full((3, 2), np.nan, np.float32), a)
    with pytest.raises(WireError, match="shape"):
        CompactOperator(3, 2, indices, weights, np.zeros((6, 67), np.float32))
    eye = RigidPivot("eye", np.array([5], np.uint32), np.zeros(3, np.float32), ((23, 1, 1),))
    with pytest.raises(WireError, match="vertex index >= V"):
        CompactOperator(3, 2, indices, weights, a, (eye,))
    with pytest.raises(WireError, match="sign"):
        RigidPivot("eye", np.array([0], np.uint32), np.zeros(3, np.float32), ((23, 1, 0),))
    wire = to_wire(op)
    wire["weights"] = wire["weights"][:-1]
    with pytest.raises(WireError) as caught:
        decode(pack(wire))
    assert caught.value.field == "weights"


def test_rigid_shifts_round_trip_and_are_checked() -> None:
    indices = np.array([[0, 1], [1, 0], [0, 0]], np.uint8)
    weights = np.ones((3, 2), np.float32)
    a = np.zeros((6, 68), np.float32)
    v, pivot = np.array([0, 2], np.uint32), np.zeros(3, np.float32)
    eye = RigidPivot("eye", v, pivot, ((23, 1, 1),), ((27, 2, 1, 0.1),))
    assert eye.shifts == ((27, 2, 1, float(np.float32(0.1))),)  # float32 like the wire
    op = CompactOperator(3, 2, indices, weights, a, (eye,))
    back = decode(encode(op))
    assert back == op
    assert isinstance(back, CompactOperator)
    assert back.rigid[0].shifts == eye.shifts
    # a part without shifts has no "shift" key: older viewers see exactly what they did
    plain = to_wire(CompactOperator(3, 2, indices, weights, a, (RigidPivot("eye", v, pivot, ()),)))
    assert "shift" not in plain["rigid"][0]
    bad_shifts: list[tuple[Any, str]] = [
        (((27, 2, 0, 0.1),), "sign"),
        (((27, 3, 1, 0.1),), "rigid.shift"),
        (((2, 2, 1, 0.1),), "rigid.shift"),
        (((27, 2, 1, float("nan")),), "finite"),
        (((27, 2, 1, 1e9),), "rigid.shift"),
        (((27, 2, 1),), r"\[fap, axis, sign, unit\]"),
        (((27, 2, 1, 0.1),) * 4, "at most 3"),
    ]
    for bad, field_text in bad_shifts:
        with pytest.raises(WireError, match=field_text):
            RigidPivot("eye", v, pivot, (), bad)
    wire = to_wire(op)
    wire["rigid"][0]["shift"] = None  # nil means absent, like every optional field
    nil = decode(pack(wire))
    assert isinstance(nil, CompactOperator)
    assert nil.rigid[0].shifts == ()
    wire["rigid"][0]["shift"] = [[27, 2, 1, "far"]]
    with pytest.raises(WireError) as caught:
        decode(pack(wire))
    assert caught.value.field == "rigid.shift"
