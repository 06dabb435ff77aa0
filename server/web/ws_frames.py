"""Server-to-client WebSocket framing (RFC 6455 §5.2), done once per message for all viewers.

A server's frames are never masked, so one message framed once is the same byte string for every
connection it goes to; only the fan-out's direct path (:mod:`server.web.uvicorn_ws`) uses it.
"""

from __future__ import annotations

import struct

_FIN_BINARY = 0x82
"""FIN bit set (unfragmented) + opcode 2 (binary)."""
_LEN16 = struct.Struct("!BBH")
_LEN64 = struct.Struct("!BBQ")


def binary_frame(payload: bytes) -> bytes:
    """One unfragmented, unmasked binary frame carrying ``payload`` (any length)."""
    n = len(payload)
    if n < 126:
        header = bytes((_FIN_BINARY, n))
    elif n < 65536:
        header = _LEN16.pack(_FIN_BINARY, 126, n)
    else:
        header = _LEN64.pack(_FIN_BINARY, 127, n)
    return header + payload
