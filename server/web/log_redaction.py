"""Secrets stay out of the log, whatever the log level.

Two places printed tokens. At debug level websockets logs every frame as its opcode with its
first 16 and last 8 bytes in hex, and a ``hello`` that ends with its token (the Python clients'
field order) showed an 8-character token whole. uvicorn logs each WebSocket's path with its
query string at INFO (``/ws/viewer?...token=...``). :class:`SecretFilter`, installed on the
loggers they use, rewrites those records: a frame becomes its opcode and length, and any
``token=``, ``password=`` or ``Authorization: Bearer`` value becomes ``***``.
"""

from __future__ import annotations

import logging
import re
from typing import Any

from websockets.frames import Frame

LOGGERS = ("uvicorn.error", "uvicorn.access", "websockets", "websockets.server")
"""The loggers uvicorn and websockets write frames and request lines to."""

_SECRET = re.compile(r"((?:token|password|secret)=)[^&\s\"']+|(Bearer\s+)[^\s\"',]+", re.I)


def redact(text: str) -> str:
    """``text`` with every token-like value replaced by ``***``."""
    return _SECRET.sub(lambda m: f"{m.group(1) or m.group(2)}***", text)


def _safe(arg: Any) -> Any:
    if isinstance(arg, Frame):
        return f"{arg.opcode.name} [{len(arg.data)} bytes]"
    if isinstance(arg, str):
        return redact(arg)
    return arg


class SecretFilter(logging.Filter):
    """Rewrites a record's message and arguments (see the module doc); never drops one."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(_safe(a) for a in record.args)
        elif isinstance(record.args, dict):
            record.args = {k: _safe(v) for k, v in record.args.items()}
        return True


def install_secret_filter() -> None:
    """Put one :class:`SecretFilter` on each of :data:`LOGGERS` (idempotent)."""
    for name in LOGGERS:
        logger = logging.getLogger(name)
        if not any(isinstance(f, SecretFilter) for f in logger.filters):
            logger.addFilter(SecretFilter())
