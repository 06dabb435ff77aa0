"""The bounds of protocol v1: what a peer may put in a message, and the WebSocket it rides on.

Every limit a validator in :mod:`protocol.messages` or :mod:`protocol.compact_operator`
enforces, and every size a connection accepts, is named here once (PROTOCOL.md §1-§3). A
limit exists so that a hostile or broken peer cannot make the receiver allocate, compute or
log without bound: each one says what it protects.
"""

from __future__ import annotations

import re
from typing import Final

from protocol.faps import EXPRESSIONS, VISEMES

SUBPROTOCOL: Final = "facecast.v1"
"""The WebSocket subprotocol (``Sec-WebSocket-Protocol``) both sides must agree on."""

VERSION: Final = 1
"""The ``v`` field of ``hello``."""

MAX_FAP_VALUE: Final = float(2**20)
"""Largest |value| accepted for a low-level FAP (FAP units); real streams stay below ~2^11."""

MAX_FPS: Final = 240.0
"""Highest frame rate a source may announce and a server may grant, frames per second."""

MAX_MESH_UNITS: Final = 1e12
"""Bound on every mesh-unit number on the wire (step, bbox diagonal, pivots)."""

STEP_RANGE: Final = (1e-30, MAX_MESH_UNITS)
"""Quantisation steps (mesh units) ``mesh_info`` and the codecs take: outside it ``1 / step``
or ``32767 · step`` leaves float32, so a decoded delta could be infinite."""

MAX_TOKEN_CHARS: Final = 256
"""Longest ``hello.token``, characters."""

MAX_TEXT_CHARS: Final = 1024
"""Bound on free text fields (``bye.reason``, ``status.message``, ``error.message``)."""

MAX_VERTICES: Final = 1 << 24
"""Most vertices a mesh may announce (``mesh_info.vertices``, ``operator.vertices``)."""

MAX_FRAME_NUMBER: Final = (1 << 53) - 1
"""Frame numbers are integers that survive a round trip through a JavaScript number."""

MAX_FACES: Final = 256
"""Most entries in ``mesh_info.faces``."""

SESSION_RE: Final = re.compile(r"[A-Za-z0-9_.-]{1,64}")
"""Session and mesh ids: safe in URLs, file names and log lines."""

MAX_ELL_WIDTH: Final = 64
"""Widest ELL row of the compact operator (feature points per vertex)."""

MAX_FEATURE_POINTS: Final = 255
"""ELL indices are uint8, so at most 255 feature points (MPEG-4 defines 84)."""

MAX_RIGID_PARTS: Final = 64
"""Most rigid parts (eyes, teeth, tongue, head ...) in one compact operator."""

NUM_VISEMES: Final = len(VISEMES)
"""Rows of ``operator.visemes``: the FAP vectors of visemes 0..14."""

NUM_EXPRESSIONS: Final = len(EXPRESSIONS)
"""Rows of ``operator.expressions``: the FAP vectors of expressions 0..6."""

RELAY_MAX_BYTES: Final = 1024
"""Largest ``fap`` message kept as :attr:`~protocol.messages.FapMessage.wire` to be relayed as
it came (66 float64 FAPs take ~700): relaying can never amplify a source's junk."""

MAX_CLIENT_MESSAGE: Final = 64 * 1024
"""Default limit on a message a server accepts from a source or viewer (FAP frames are ~0.5 KB)."""

MAX_SERVER_MESSAGE: Final = 256 * 1024 * 1024
"""Limit on a message a client accepts from the server (PROTOCOL.md §1: the compact operator of
a large mesh is the biggest, V × W × 13 bytes and more)."""

__all__ = [
    "MAX_CLIENT_MESSAGE",
    "MAX_ELL_WIDTH",
    "MAX_FACES",
    "MAX_FAP_VALUE",
    "MAX_FEATURE_POINTS",
    "MAX_FPS",
    "MAX_FRAME_NUMBER",
    "MAX_MESH_UNITS",
    "MAX_RIGID_PARTS",
    "MAX_SERVER_MESSAGE",
    "MAX_TEXT_CHARS",
    "MAX_TOKEN_CHARS",
    "MAX_VERTICES",
    "NUM_EXPRESSIONS",
    "NUM_VISEMES",
    "RELAY_MAX_BYTES",
    "SESSION_RE",
    "STEP_RANGE",
    "SUBPROTOCOL",
    "VERSION",
]
