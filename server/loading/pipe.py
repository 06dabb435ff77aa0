"""What crosses the pipe between the server and a weights child: length-prefixed msgpack
messages, arrays without pickle, and errors rebuilt as their own type.

Nothing is pickled either way: a job is named ``"module:qualname"``, its arguments and every
message are msgpack, and arrays travel as dtype, shape and raw bytes (:func:`pack_arrays`).
"""

from __future__ import annotations

import contextlib
import signal
import struct
import traceback
from collections.abc import Callable, Mapping
from typing import IO, Any

import msgpack
import numpy as np
from numpy.typing import NDArray

from protocol.errors import TableError
from server import errors as server_errors
from server.errors import ServerError

ProgressFn = Callable[[str, int, int], None]

FORMAT = "facecast-weights-process/1"
"""Tag of the :func:`pack_arrays` payload."""
_HEADER = struct.Struct("<Q")
"""Length prefix of each message on the pipes."""

_RETURNED_TYPES: dict[str, type[Exception]] = {
    f"{cls.__module__}.{cls.__qualname__}": cls
    for cls in (
        server_errors.ServerError,
        server_errors.MeshError,
        server_errors.FdpError,
        server_errors.WeightsError,
        server_errors.ConfigError,
        TableError,
    )
}
"""Exceptions a child's error comes back as: their constructor takes the message alone."""


class WeightsProcessError(ServerError):
    """A child process ended without a result (it died, was killed, or the server stopped)."""


class RemoteError(ServerError):
    """An exception raised in a child, of a type that is not sent back as itself.

    ``type_name`` is its class (``module.Name``); ``str()`` is its message;
    ``child_traceback`` is the traceback formatted in the child.
    """

    def __init__(self, type_name: str, message: str, child_traceback: str = "") -> None:
        super().__init__(message)
        self.type_name = type_name
        self.child_traceback = child_traceback


def exit_description(code: int | None) -> str:
    """``weights process exited with code N`` (and the signal's name when N < 0)."""
    text = f"weights process exited with code {code}"
    if code is not None and code < 0:
        with contextlib.suppress(ValueError):
            text += f" ({signal.Signals(-code).name})"
    return text


def error_message(exc: BaseException) -> list[str]:
    """``["error", type name, message, traceback]`` for the pipe."""
    cls = type(exc)
    tb = "".join(traceback.format_exception(exc))
    return ["error", f"{cls.__module__}.{cls.__qualname__}", str(exc), tb]


def rebuild_error(type_name: str, message: str, child_traceback: str = "") -> Exception:
    """The child's exception in the parent: its own type when that is a server error (the
    message alone rebuilds it), else a :class:`RemoteError` naming the type."""
    cls = _RETURNED_TYPES.get(type_name)
    if cls is not None:
        return cls(message)
    return RemoteError(type_name, message, child_traceback)


# -- arrays without pickle -----------------------------------------------------------------------


def pack_arrays(meta: Mapping[str, Any], arrays: Mapping[str, NDArray[Any]]) -> bytes:
    """One msgpack map: ``meta`` (msgpack types) and each array as dtype, shape, raw bytes."""
    packed = {}
    for name, arr in arrays.items():
        a = np.asarray(arr)  # not ascontiguousarray: it makes 0-d arrays 1-d
        if a.dtype.hasobject:
            raise TypeError(f"array {name!r} holds Python objects; it cannot be packed")
        packed[name] = [a.dtype.str, list(a.shape), a.tobytes()]
    data: bytes = msgpack.packb(
        {"format": FORMAT, "meta": dict(meta), "arrays": packed}, use_bin_type=True
    )
    return data


def unpack_arrays(data: bytes) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
    """The inverse of :func:`pack_arrays`; the arrays are writable copies."""
    doc = msgpack.unpackb(data, raw=False)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ValueError(f"not a {FORMAT} payload")
    arrays: dict[str, NDArray[Any]] = {}
    for name, (dtype, shape, raw) in doc["arrays"].items():
        kind = np.dtype(dtype)
        if kind.hasobject:
            raise ValueError(f"array {name!r} has an object dtype")
        arrays[name] = np.frombuffer(raw, dtype=kind).reshape(shape).copy()
    return doc["meta"], arrays


# -- framing -------------------------------------------------------------------------------------


def write_frame(out: IO[bytes], message: object) -> None:
    data = msgpack.packb(message, use_bin_type=True)
    out.write(_HEADER.pack(len(data)))
    out.write(data)
    out.flush()


def read_frame(stream: IO[bytes]) -> Any:
    """The next message, or None at the end of the stream (a short frame is an end too)."""
    header = stream.read(_HEADER.size)
    if len(header) < _HEADER.size:
        return None
    (size,) = _HEADER.unpack(header)
    data = stream.read(size)
    if len(data) < size:
        return None
    return msgpack.unpackb(data, raw=False)
