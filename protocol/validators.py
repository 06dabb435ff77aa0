"""Field checks shared by the message types and the wire decoder.

Each check takes a value as a peer sent it (or as a caller built a message with) and the name
of its wire field, returns it normalised, or raises :class:`~protocol.errors.WireError` with
close code 1007 naming the field (PROTOCOL.md §2: "int" fields take integers only, never
booleans; numbers are finite). So a message built locally with bad values fails exactly as one
received from a peer does.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from protocol.errors import CLOSE_CODES, WireError
from protocol.limits import MAX_TEXT_CHARS, SESSION_RE, VERSION


def bad_field(message: str, fld: str | None) -> WireError:
    """The error for a field that is missing, of the wrong type or out of range (1007)."""
    return WireError(message, CLOSE_CODES["bad_field"], field=fld)


def check_int(value: object, fld: str, lo: int, hi: int) -> int:
    """An integer in ``lo..hi`` (numpy integers accepted, booleans not)."""
    if type(value) is int:  # what msgpack gives: skip the union isinstance tests
        if lo <= value <= hi:
            return value
    elif isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise bad_field(f"expected an integer, got {type(value).__name__}", fld)
    if not lo <= value <= hi:
        raise bad_field(f"{value} is out of range {lo}..{hi}", fld)
    return int(value)


def check_float(
    value: object, fld: str, lo: float = -math.inf, hi: float = math.inf, *, open_lo: bool = False
) -> float:
    """A finite number in ``[lo, hi]`` (``(lo, hi]`` with ``open_lo``), as a float."""
    if type(value) is float:  # what msgpack gives: skip the union isinstance tests
        number = value
    elif isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise bad_field(f"expected a number, got {type(value).__name__}", fld)
    else:
        number = float(value)
    if not math.isfinite(number):
        raise bad_field(f"{number} is not a finite number", fld)
    if number < lo or number > hi or (open_lo and number == lo):
        left = "(" if open_lo else "["
        raise bad_field(f"{number} is out of range {left}{lo}, {hi}]", fld)
    return number


def optional_flag(obj: Mapping[str, Any], key: str) -> Any:
    """An optional flag as sent: False when absent or nil (§2: both mean "not given")."""
    value = obj.get(key)
    return False if value is None else value


def check_bool(value: object, fld: str) -> bool:
    """true or false, nothing that merely converts to one."""
    if not isinstance(value, bool):
        raise bad_field(f"expected true/false, got {type(value).__name__}", fld)
    return value


def check_text(value: object, fld: str, limit: int = MAX_TEXT_CHARS) -> str:
    """A string of at most ``limit`` characters."""
    if not isinstance(value, str):
        raise bad_field(f"expected a string, got {type(value).__name__}", fld)
    if len(value) > limit:
        raise bad_field(f"{len(value)} characters, at most {limit} allowed", fld)
    return value


def check_optional_text(value: object, fld: str, limit: int = MAX_TEXT_CHARS) -> str | None:
    """None, or a string of at most ``limit`` characters."""
    return None if value is None else check_text(value, fld, limit)


def check_ident(value: object, fld: str) -> str:
    """A session or mesh id: 1..64 characters of ``[A-Za-z0-9_.-]``."""
    text = check_text(value, fld, 64)
    if not SESSION_RE.fullmatch(text):
        raise bad_field(f"{text!r} is not 1..64 characters of [A-Za-z0-9_.-]", fld)
    return text


def check_bytes(value: object, fld: str) -> bytes:
    """Binary data (msgpack ``bin``) as bytes."""
    if isinstance(value, bytes):
        return value
    if isinstance(value, bytearray | memoryview):
        return bytes(value)
    raise bad_field(f"expected binary data, got {type(value).__name__}", fld)


def check_version(version: object) -> None:
    """``hello.v``: an integer, and the one this peer speaks (else 1002, PROTOCOL.md §5)."""
    if isinstance(version, bool) or not isinstance(version, int):
        raise bad_field(f"expected an integer, got {type(version).__name__}", "v")
    if version != VERSION:
        raise WireError(
            f"protocol version {version} is not supported; this peer speaks v{VERSION}",
            CLOSE_CODES["bad_version"],
            field="v",
        )


def check_array(value: object, fld: str, dtype: type[np.generic], shape: tuple[int, ...]) -> Any:
    """A read-only C-contiguous array of ``dtype`` and ``shape``, finite if floating.

    ``value`` is little-endian binary (the wire form) or an array (a locally built message,
    copied so that freezing it leaves the caller's array alone).
    """
    if isinstance(value, bytes | bytearray | memoryview):
        expected = int(np.prod(shape)) * np.dtype(dtype).itemsize
        if len(value) != expected:
            raise bad_field(f"{len(value)} bytes, expected {expected} for shape {shape}", fld)
        array = np.frombuffer(value, dtype=np.dtype(dtype).newbyteorder("<")).reshape(shape)
        array = array.astype(dtype)
    elif isinstance(value, np.ndarray):
        if value.shape != shape:
            raise bad_field(f"shape {value.shape}, expected {shape}", fld)
        # a private read-only copy: freezing the caller's array would break its owner
        array = np.array(value, dtype=dtype, order="C", copy=True)
    else:
        raise bad_field(f"expected an array or binary data, got {type(value).__name__}", fld)
    if array.dtype.kind == "f" and not np.all(np.isfinite(array)):
        raise bad_field("contains NaN or infinity", fld)
    array.flags.writeable = False
    return array


def required(obj: Mapping[str, Any], key: str) -> Any:
    """``obj[key]``, or the 1007 error naming the missing key."""
    if key not in obj:
        raise bad_field("required key is missing", key)
    return obj[key]


def set_field(obj: object, name: str, value: object) -> None:
    """Assign a field of a frozen dataclass from its own ``__post_init__`` (normalising)."""
    object.__setattr__(obj, name, value)
