"""Protocol v1 message types: validated when built locally, compared by value, and the one
table of close codes."""

from __future__ import annotations

import pytest

from protocol.errors import CLOSE_CODES, CloseCode, WireError
from protocol.frame import FapFrame
from protocol.messages import (
    Codec,
    DeltaFrame,
    ErrorMessage,
    FapMessage,
    MeshInfo,
    SourceHello,
    Status,
    ViewerHello,
    Welcome,
)


def test_local_construction_is_validated_too() -> None:
    with pytest.raises(WireError, match="session"):
        SourceHello("has space", 30.0)
    with pytest.raises(WireError) as caught:
        ViewerHello("a", codec="jpeg")  # type: ignore[arg-type]
    assert caught.value.field == "codec"
    with pytest.raises(WireError, match="2\\^20"):
        FapMessage(FapFrame.from_mapping({3: 2.0**21}))
    assert ViewerHello("a", codec="q16").codec is Codec.Q16  # type: ignore[arg-type]


def test_close_code_table_uses_only_rfc6455_codes() -> None:
    assert set(CLOSE_CODES.values()) <= set(CloseCode)
    assert CLOSE_CODES["text_frame"] == 1003
    assert CLOSE_CODES["too_big"] == 1009
    assert CLOSE_CODES["auth"] == 1008


def test_messages_compare_by_value() -> None:
    a = DeltaFrame(1, None, 2.0, Codec.F32, b"\x00" * 12)
    assert a == DeltaFrame(1, None, 2.0, "f32", bytearray(12))  # type: ignore[arg-type]
    assert Status(True, 1.0) != Status(False, 1.0)
    assert MeshInfo("m", 1, "q16", 1.0, 1.0, faces=["m"]).faces == ("m",)  # type: ignore[arg-type]
    assert Welcome("s", 30) == Welcome("s", 30.0)
    assert ErrorMessage(1008, "x") == ErrorMessage(1008, "x")
