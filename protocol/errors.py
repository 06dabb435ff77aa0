"""Errors raised by the ``protocol`` package.

Hierarchy (one root, so callers can catch everything this package raises)::

    ProtocolError                 root of the protocol package
    +-- TableError                a FAP number, feature point or table lookup is invalid
    +-- FapFileError              a ``.fap`` file cannot be read (carries file:line)
    +-- WireError                 a wire message violates protocol v1 (carries a close code)
        +-- CodecError            a vertex-delta payload cannot be encoded or decoded
"""

from __future__ import annotations

from enum import IntEnum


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
