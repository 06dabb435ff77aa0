"""Errors raised by the ``protocol`` package.

Hierarchy (one root, so callers can catch everything this package raises)::

    ProtocolError                 root of the protocol package
    +-- TableError                a FAP number, feature point or table lookup is invalid
    +-- FapFileError              a ``.fap`` file cannot be read (carries file:line)
    +-- WireError                 a wire message violates protocol v1 (carries a close code)
        +-- CodecError            a vertex-delta payload cannot be encoded or decoded

Close codes are mapped in one place: :data:`CLOSE_CODES` (mirrored as the table in PROTOCOL.md
§5), from the name of a protocol fault to the WebSocket close code of the :class:`WireError`
that reports it.
"""

from __future__ import annotations

from collections.abc import Mapping
from enum import IntEnum
from typing import Final


class CloseCode(IntEnum):
    """WebSocket close codes (RFC 6455 §7.4.1) that protocol v1 uses."""

    NORMAL = 1000
    GOING_AWAY = 1001
    PROTOCOL_ERROR = 1002
    UNSUPPORTED_DATA = 1003
    INVALID_PAYLOAD = 1007
    POLICY_VIOLATION = 1008
    MESSAGE_TOO_BIG = 1009
    INTERNAL_ERROR = 1011
    TRY_AGAIN_LATER = 1013


# --- the one place that maps protocol faults to WebSocket close codes ------------------------
CLOSE_CODES: Final[Mapping[str, CloseCode]] = {
    "normal": CloseCode.NORMAL,  # bye, or server shutdown of a finished session
    "going_away": CloseCode.GOING_AWAY,  # server shutting down / page closed
    "wrong_state": CloseCode.PROTOCOL_ERROR,  # message not allowed in this state or role
    "unknown_type": CloseCode.PROTOCOL_ERROR,  # "type" is not a v1 message type
    "bad_version": CloseCode.PROTOCOL_ERROR,  # hello.v is not 1
    "text_frame": CloseCode.UNSUPPORTED_DATA,  # v1 is binary-only
    "bad_msgpack": CloseCode.INVALID_PAYLOAD,  # not msgpack, trailing bytes, not a map
    "bad_field": CloseCode.INVALID_PAYLOAD,  # missing key, wrong type, out of range, bad size
    "bad_payload": CloseCode.INVALID_PAYLOAD,  # delta payload does not decode (CodecError)
    "auth": CloseCode.POLICY_VIOLATION,  # bad or missing token
    "rate": CloseCode.POLICY_VIOLATION,  # source sends faster than max_fps allows
    "too_big": CloseCode.MESSAGE_TOO_BIG,  # message larger than the receiver's limit
    "internal": CloseCode.INTERNAL_ERROR,  # server bug
    "try_again": CloseCode.TRY_AGAIN_LATER,  # server full
}


def close_code(fault: str) -> CloseCode:
    """The close code for a fault name in :data:`CLOSE_CODES`."""
    return CLOSE_CODES[fault]


class ProtocolError(Exception):
    """Root of every error the ``protocol`` package raises."""


class TableError(ProtocolError, ValueError):
    """A FAP number, feature point label or table entry is not valid MPEG-4."""


class FapFileError(ProtocolError):
    """A ``.fap`` file cannot be read: says where (file:line) and what was expected."""

    def __init__(self, message: str, *, source: str = "<fap>", line: int | None = None) -> None:
        self.source = source
        self.line = line
        self.reason = message
        where = f"{source}:{line}" if line is not None else source
        super().__init__(f"{where}: {message}")


class WireError(ProtocolError):
    """A message breaks protocol v1; ``close_code`` is the WebSocket close code to use.

    ``field`` names the offending message field when there is one.
    """

    def __init__(
        self,
        message: str,
        close_code: CloseCode = CloseCode.PROTOCOL_ERROR,
        *,
        field: str | None = None,
    ) -> None:
        self.close_code = CloseCode(close_code)
        self.field = field
        self.reason = message
        prefix = f"{field}: " if field else ""
        super().__init__(f"{prefix}{message}")


class CodecError(WireError):
    """A vertex-delta payload is malformed or cannot be encoded with the chosen codec."""

    def __init__(self, message: str, *, field: str | None = "payload") -> None:
        super().__init__(message, CloseCode.INVALID_PAYLOAD, field=field)
