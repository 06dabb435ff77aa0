"""Edges of the protocol package: invariants, nil, labels, bounds, writer exits."""

from __future__ import annotations

import io
import warnings

import msgpack
import numpy as np
import pytest

from protocol.codecs import decode_deltas, encode_deltas
from protocol.compact_operator import CompactOperator, RigidPivot
from protocol.errors import CodecError, FapFileError, ProtocolError, TableError, WireError
from protocol.fapfile.quirks import Quirk
from protocol.fapfile.reader import read_fap
from protocol.fapfile.writer import FapWriter, write_fap
from protocol.faps import NUM_FAPS, fap, fap_index
from protocol.feature_points import FeaturePoint
from protocol.frame import FapFrame, Viseme
from protocol.messages import Codec, FapMessage, MeshInfo, ViewerHello
from protocol.wire import decode, encode

V = 4


def _frame_with_stray_value() -> FapFrame:
    values = np.zeros(NUM_FAPS, np.float32)
    values[2], values[10] = 100.0, 7.0  # FAP 3 masked, FAP 11 not
    mask = np.zeros(NUM_FAPS, bool)
    mask[2] = True
    return FapFrame(values, mask)


def test_unmasked_values_are_zero_so_every_copy_of_a_frame_agrees() -> None:
    frame = _frame_with_stray_value()
    assert frame.get(11) == 0.0  # the server deforms with what the wire and the file carry
    assert frame.get(3) == 100.0
    message = decode(encode(FapMessage(frame)))
    assert isinstance(message, FapMessage)
    assert message.frame == frame
    back = read_fap(write_fap([frame], 25)).frames[0]
    assert back.as_mapping() == frame.as_mapping() == {3: 100.0}
    np.testing.assert_array_equal(back.values, frame.values)


def test_a_viseme_set_after_the_frame_was_built_gives_a_readable_file() -> None:
    frame = FapFrame.from_mapping({3: 100})
    frame.viseme = Viseme(3)
    back = read_fap(write_fap([frame], 25), strict=True).frames[0]
    assert back.viseme == Viseme(3)
    assert back.get(3) == 100.0


def _viewer_hello(**extra: object) -> bytes:
    body = {"type": "hello", "role": "viewer", "v": 1, "session": "demo", "codec": "q16z"}
    return msgpack.packb({**body, **extra})


def test_nil_optional_flags_mean_not_given() -> None:
    hello = decode(_viewer_hello(compact=None))
    assert isinstance(hello, ViewerHello)
    assert hello.compact is False
    info = encode(MeshInfo("demo", V, Codec.Q16Z, 0.001, 1.0, True))
    raw = msgpack.unpackb(info)
    raw["compact"] = None
    back = decode(msgpack.packb(raw))
    assert isinstance(back, MeshInfo)
    assert back.compact is False
    with pytest.raises(WireError) as err:
        decode(_viewer_hello(compact=1))  # still a flag, not a number
    assert err.value.field == "compact"


def _operator_wire(**changes: object) -> bytes:
    eye = RigidPivot("eye", np.array([1], np.uint32), np.zeros(3, np.float32), ((23, 1, 1),))
    op = CompactOperator(
        V,
        1,
        np.zeros((V, 1), np.uint8),
        np.ones((V, 1), np.float32),
        np.zeros((3, NUM_FAPS), np.float32),
        (eye,),
    )
    raw = msgpack.unpackb(encode(op))
    for key, value in changes.items():
        if key == "pivot":
            raw["rigid"][0]["pivot"] = value
        else:
            raw[key] = value
    return msgpack.packb(raw)


def test_an_operator_with_nil_rigid_has_no_rigid_parts() -> None:
    op = decode(_operator_wire(rigid=None))
    assert isinstance(op, CompactOperator)
    assert op.rigid == ()


@pytest.mark.parametrize("pivot", [[1e300, 0.0, 0.0], [0.0, -1e13, 0.0]])
def test_a_pivot_beyond_float32_is_out_of_range_not_a_warning(pivot: list[float]) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an overflow warning used to escape decode()
        with pytest.raises(WireError, match="out of range") as err:
            decode(_operator_wire(pivot=pivot))
    assert err.value.field == "rigid.pivot"


def test_a_binary_pivot_is_refused_as_javascript_refuses_it() -> None:
    with pytest.raises(WireError, match=r"\[x, y, z\]"):
        decode(_operator_wire(pivot=np.zeros(3, np.float32).tobytes()))


@pytest.mark.parametrize(
    "label", ["².1", "2.²", (2,), ("a", "b"), (2, 10, 1), (True, 1), 2.1, None, 210]
)
def test_feature_point_labels_that_are_not_labels_raise_table_error(label: object) -> None:
    with pytest.raises(TableError):
        FeaturePoint.parse(label)  # type: ignore[arg-type]


def test_feature_point_tuples_take_any_integer_type() -> None:
    assert FeaturePoint.parse((np.int64(2), 10)) == FeaturePoint.parse("2.10")  # type: ignore[arg-type]
    assert FeaturePoint.parse([3, 5]) == FeaturePoint.parse("3.5")  # type: ignore[arg-type]


def test_fap_lookup_by_odd_keys() -> None:
    assert fap_index(np.int64(3)) == 2  # type: ignore[arg-type]  # np.flatnonzero(mask) + 1
    assert fap("3").number == 3
    for key in ("²", "3.0", 3.0, True):
        with pytest.raises(TableError):
            fap(key)  # type: ignore[arg-type]
    with pytest.raises(TableError, match="out of range"):
        fap_index(np.int64(69))  # type: ignore[arg-type]


def _fap_text(header_fps: str, first_number: str = "0") -> str:
    mask = " ".join(["0", "0", "1"] + ["0"] * (NUM_FAPS - 3))
    return f"2.1 x {header_fps} 2\n{mask}\n{first_number} 10\n{mask}\n1 20\n"


@pytest.mark.parametrize("fps", ["1e-320", "5e-324", "1e7"])
def test_a_header_rate_no_timestamp_survives_is_refused_at_its_line(fps: str) -> None:
    with pytest.raises(FapFileError, match=r":1: header frame rate") as err:
        read_fap(_fap_text(fps))
    assert "frames per second" in str(err.value)


@pytest.mark.parametrize("number", ["-5", "999999999999999999"])
def test_a_frame_number_the_wire_cannot_carry_is_renumbered_and_reported(number: str) -> None:
    fap_file = read_fap(_fap_text("25", number))
    assert fap_file.frames[0].number == 0
    assert fap_file.counts[Quirk.FRAME_NUMBERING] == 1
    encode(FapMessage(fap_file.frames[0]))  # sendable
    with pytest.raises(FapFileError, match=":3:"):
        read_fap(_fap_text("25", number), strict=True)


@pytest.mark.parametrize("step", [1e36, 5e-324, 0.0, -1.0, float("nan"), True])
def test_codec_steps_outside_float32_reach_are_refused(step: float) -> None:
    payload = np.array([32767, 0, 0], dtype="<i2").tobytes()
    with pytest.raises(CodecError) as err:
        decode_deltas("q16", payload, 1, step)
    assert err.value.field == "step"
    with pytest.raises(CodecError):
        encode_deltas("q16", np.zeros((1, 3), np.float32), step)


def test_a_writer_failing_mid_file_keeps_the_callers_error() -> None:
    class Unseekable(io.StringIO):
        def seekable(self) -> bool:
            return False

    def write_one(then_fail: bool) -> None:
        with FapWriter(Unseekable(), 25.0, nframes=3) as writer:
            writer.write(FapFrame.from_mapping({3: 1.0}))
            if then_fail:
                raise RuntimeError("encoder crashed")

    with pytest.raises(RuntimeError, match="encoder crashed"):
        write_one(then_fail=True)
    # without an error, a short file is still reported
    with pytest.raises(FapFileError, match="declared 3 frames but 1"):
        write_one(then_fail=False)


def test_every_error_above_is_a_protocol_error() -> None:
    assert all(issubclass(e, ProtocolError) for e in (CodecError, FapFileError, TableError))
