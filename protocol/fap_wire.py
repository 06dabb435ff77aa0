"""The ``fap`` message on the wire: defined once, and every encoder and decoder built from it.

:data:`FAP_WIRE` is the definition (PROTOCOL.md §3): the message's keys and the order they are
written in, the FAP numbers its ``f`` map may carry, and the field counts of FAP 1 (viseme)
and FAP 2 (expression). Everything below is derived from it, not spelled again:

* the general paths: :func:`fap_to_wire` (a frame → the msgpack-ready map) and
  :func:`fap_from_wire` (a decoded map → a checked frame, or the WireError);
* the fast paths, which stand in for them on the per-frame hot path: :func:`fast_fap_message`
  (decoding), :func:`fast_fap_bytes` (encoding) and :func:`encode_fap_f32` (the float32 relay
  form sent to compact viewers);
* :func:`relayable`, whether received bytes may be forwarded as they came.

A fast path gives exactly what the general one gives, or says "not mine" (None) and the caller
takes the general path: ``tests/property/test_fap_wire.py`` checks that on generated valid and
hostile messages. :mod:`protocol.wire` dispatches to these for every ``fap`` message.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Final

import msgpack
import numpy as np
from numpy.typing import NDArray

from protocol.errors import ProtocolError
from protocol.faps import NUM_FAPS, fap_index
from protocol.frame import (
    Expression,
    FapFrame,
    Viseme,
    expression_fields_valid,
    viseme_fields_valid,
)
from protocol.limits import MAX_FAP_VALUE, MAX_FRAME_NUMBER, RELAY_MAX_BYTES
from protocol.messages import FapMessage
from protocol.validators import bad_field, check_float, check_int, required


@dataclass(frozen=True, slots=True)
class FapWireForm:
    """The keys and shape of the ``fap`` map.

    Attributes:
        type_key, type_name: the ``"type": "fap"`` entry every message map starts with.
        number: key of the frame number, an int in 0..2^53-1 (required).
        values: key of the map FAP number → value in FAP units, |value| <= 2^20 (required).
        timestamp: key of the capture time, a finite number of seconds (optional).
        viseme: key of FAP 1's fields, a list of ``viseme_fields`` ints (optional).
        expression: key of FAP 2's fields, a list of ``expression_fields`` ints (optional).
        low_level: the FAP numbers the ``values`` map may carry (FAP 1 and 2 never are).
    """

    type_key: str = "type"
    type_name: str = "fap"
    number: str = "n"
    values: str = "f"
    timestamp: str = "t"
    viseme: str = "vis"
    expression: str = "exp"
    low_level: range = range(3, NUM_FAPS + 1)
    viseme_fields: int = 4
    expression_fields: int = 6

    @property
    def keys(self) -> tuple[str, ...]:
        """Every key, in the order :func:`fast_fap_bytes` and :func:`fap_to_wire` write them:
        the required ones first, so the ``values`` map starts at a known offset."""
        return (
            self.type_key,
            self.number,
            self.values,
            self.timestamp,
            self.viseme,
            self.expression,
        )

    @property
    def relay_keys(self) -> tuple[str, ...]:
        """The order :func:`encode_fap_f32` writes them: the timestamp before the values (as
        the golden vector ``fap_float32`` has it)."""
        return (
            self.type_key,
            self.number,
            self.timestamp,
            self.values,
            self.viseme,
            self.expression,
        )


FAP_WIRE: Final = FapWireForm()
"""The ``fap`` message's wire form."""

FAP_KEYS: Final = frozenset(FAP_WIRE.keys)
"""The protocol fields of a ``fap`` map (anything else is a forward-compatible extra)."""

_W = FAP_WIRE
_FIRST = _W.low_level.start
_LOW = fap_index(_FIRST)
"""Index in a frame's values of the first low-level FAP: FAP 1 and 2 come before it."""
_COUNT = len(_W.low_level)


# --- the general paths -------------------------------------------------------------------------
def _fap_map(frame: FapFrame) -> dict[int, float | int]:
    idx = np.flatnonzero(frame.mask[_LOW:]) + _LOW
    values: list[float] = frame.values[idx].tolist()
    # .fap values are mostly integers: a msgpack int is 1-3 bytes where a float64 is 9
    return {
        n: int(v) if v.is_integer() else v for n, v in zip((idx + 1).tolist(), values, strict=True)
    }


def fap_to_wire(frame: FapFrame) -> dict[str, Any]:
    """The msgpack-ready ``fap`` map of ``frame`` (absent optionals left out)."""
    out: dict[str, Any] = {_W.type_key: _W.type_name, _W.number: frame.number}
    out[_W.values] = _fap_map(frame)
    if frame.timestamp is not None:
        out[_W.timestamp] = float(frame.timestamp)
    if frame.viseme is not None:
        out[_W.viseme] = list(frame.viseme.fields())
    if frame.expression is not None:
        out[_W.expression] = list(frame.expression.fields())
    return out


def _fields(value: object, fld: str, count: int, cls: Any) -> Any:
    if value is None:
        return None
    if not isinstance(value, list) or len(value) != count:
        raise bad_field(f"expected a list of {count} integers", fld)
    ints = [check_int(v, fld, 0, 255) for v in value]
    try:
        return cls(*ints)
    except ProtocolError as exc:
        raise bad_field(str(exc), fld) from exc


def fap_from_wire(obj: Mapping[str, Any]) -> FapFrame:
    """The frame of a decoded ``fap`` map, every field checked; raises WireError (1007)."""
    number = check_int(required(obj, _W.number), _W.number, 0, MAX_FRAME_NUMBER)
    t = obj.get(_W.timestamp)
    timestamp = None if t is None else check_float(t, _W.timestamp)
    faps = required(obj, _W.values)
    if not isinstance(faps, dict):
        raise bad_field(
            f"expected a map of FAP number → value, got {type(faps).__name__}", _W.values
        )
    if len(faps) > NUM_FAPS:
        raise bad_field(f"{len(faps)} entries, at most {_COUNT} low-level FAPs", _W.values)
    values = np.zeros(NUM_FAPS, dtype=np.float32)
    mask = np.zeros(NUM_FAPS, dtype=np.bool_)
    for key, value in faps.items():
        n = check_int(key, _W.values, _FIRST, _W.low_level.stop - 1)
        i = fap_index(n)
        values[i] = check_float(value, f"{_W.values}.{n}", -MAX_FAP_VALUE, MAX_FAP_VALUE)
        mask[i] = True
    viseme = _fields(obj.get(_W.viseme), _W.viseme, _W.viseme_fields, Viseme)
    expression = _fields(obj.get(_W.expression), _W.expression, _W.expression_fields, Expression)
    return FapFrame(values, mask, viseme, expression, number, timestamp)


# --- the fast decoder ----------------------------------------------------------------------
# Every source sends one ``fap`` per frame, so decoding it dominates the relay's per-frame cost.
# fast_fap_message() enforces the rules of fap_from_wire() + FapMessage/FapFrame.__post_init__
# on what unpack() returns, with a few whole-map passes in C (bytes(), a type-set test,
# math.hypot, a struct packer) instead of two helper calls per FAP, and builds the frame without
# re-checking it. It only ever says "valid, here is the message" or "not mine" (None): the
# caller then hands the map to the general path, which accepts it or raises its usual error. So
# the accepted set, the decoded frames and every error (message, close code, field) are the
# general path's.

_FAP_KEY_BYTES: Final = bytes(_W.low_level)
"""The low-level FAP numbers as bytes, ascending: what ``bytes(f)`` is for a full frame."""

_KEY_TO_INDEX: Final = bytes.maketrans(bytes(range(1, 256)), bytes(range(255)))
"""``bytes.translate`` table: FAP number n → its index n - 1."""

_NUMBER_TYPES: Final = frozenset((int, float))
"""The exact msgpack number types (bool, a subclass of int, is not one)."""

_INT_ONLY: Final = frozenset((int,))

_PACK_F32: Final = tuple(struct.Struct(f"<{n}f") for n in range(NUM_FAPS + 1))
"""Packers of n float32s, rounding each number as numpy's float64 → float32 cast does."""

_PACK_I32: Final = tuple(struct.Struct(f"<{n}i") for n in range(NUM_FAPS + 1))
"""Packers of n int32s: ints within ±2^20 convert to float32 exactly from there, and faster."""

_FAP_NORM_LIMIT: Final = MAX_FAP_VALUE * (1.0 - 2.0**-40)
"""Below this Euclidean norm, every value is within ±2^20 despite the rounding of hypot()."""

_FULL_MASK: Final = np.array([False] * _LOW + [True] * _COUNT, dtype=np.bool_)
_FULL_MASK.flags.writeable = False

# dtypes passed positionally: numpy parses keyword arguments slowly, by its own standards
_F32: Final = np.dtype(np.float32)
_LE_F32: Final = np.dtype("<f4")  # what the struct packers write, on any host
_LE_I32: Final = np.dtype("<i4")
_U8: Final = np.dtype(np.uint8)
_INTP: Final = np.dtype(np.intp)
_BOOL: Final = np.dtype(np.bool_)


def _fast_values(
    faps: dict[Any, Any],
) -> tuple[NDArray[np.float32], NDArray[np.bool_]] | None:
    """(68,) values and mask of a valid ``f`` map as msgpack decodes it, else None.

    Each check is one C-level pass over the map; the comments say why it is enough.
    """
    try:
        # ints 0..255 only: a float, str, bytes or None key raises, bool passes as 0/1
        keys = bytes(faps)
    except (TypeError, ValueError):
        return None
    if keys.translate(None, _FAP_KEY_BYTES):  # some key (True/False included) not low-level
        return None
    numbers = tuple(faps.values())  # built once: the C calls below take it as their args
    kinds = set(map(type, numbers))
    if not kinds <= _NUMBER_TYPES:
        return None
    # Every |value| <= their norm, so one cheap pass bounds them all (inf and NaN fail the
    # comparison). Only a frame of many large values needs the exact test of each.
    if not math.hypot(*numbers) < _FAP_NORM_LIMIT and not (
        np.abs(np.array(numbers, dtype=np.float64)).max(initial=0.0) <= MAX_FAP_VALUE
    ):
        return None
    count = len(keys)
    if kinds == _INT_ONLY:  # .fap replays
        packed = np.frombuffer(_PACK_I32[count].pack(*numbers), _LE_I32)
    else:
        packed = np.frombuffer(_PACK_F32[count].pack(*numbers), _LE_F32)
    values = np.zeros(NUM_FAPS, _F32)
    if keys == _FAP_KEY_BYTES:  # every low-level FAP, in order: what encoders write
        values[_LOW:] = packed
        return values, _FULL_MASK.copy()
    # intp: numpy converts any other index dtype first, which costs more than this cast
    index = np.frombuffer(keys.translate(_KEY_TO_INDEX), _U8).astype(_INTP)
    values[index] = packed
    mask = np.zeros(NUM_FAPS, _BOOL)
    mask[index] = True
    return values, mask


def _fast_timestamp(obj: dict[str, Any]) -> tuple[bool, float | None]:
    """(valid, the timestamp as a float or None) of a ``fap`` map, for the fast decoder."""
    timestamp = obj.get(_W.timestamp)
    if timestamp is None:
        return True, None
    kind = type(timestamp)
    if kind is float:
        return timestamp - timestamp == 0.0, timestamp  # inf and NaN give NaN
    if kind is int:
        return True, float(timestamp)
    return False, None


def fast_fap_message(obj: dict[str, Any]) -> FapMessage | None:
    """The message for a valid ``fap`` map as :func:`protocol.wire.unpack` returns it, else
    None (anything invalid or unusual), which means: ask the general path."""
    number = obj.get(_W.number)
    if type(number) is not int or not 0 <= number <= MAX_FRAME_NUMBER:
        return None
    valid, timestamp = _fast_timestamp(obj)
    faps = obj.get(_W.values)
    if not valid or type(faps) is not dict:
        return None
    arrays = _fast_values(faps)
    if arrays is None:
        return None
    values, mask = arrays
    viseme = None
    vis = obj.get(_W.viseme)
    if vis is not None:
        if type(vis) is not list or len(vis) != _W.viseme_fields:
            return None
        if not viseme_fields_valid(*vis):
            return None
        viseme = Viseme.from_checked(*vis)
        mask[fap_index(1)] = True
    expression = None
    exp = obj.get(_W.expression)
    if exp is not None:
        if type(exp) is not list or len(exp) != _W.expression_fields:
            return None
        if not expression_fields_valid(*exp):
            return None
        expression = Expression.from_checked(*exp)
        mask[fap_index(2)] = True
    frame = FapFrame.from_checked(values, mask, viseme, expression, number, timestamp)
    return FapMessage.from_checked(frame)


def relayable(data: bytes | bytearray | memoryview, obj: Mapping[str, Any]) -> bool:
    """Whether the bytes a fast-decoded ``fap`` came in may be relayed to viewers as they are:
    small, with no field a viewer would have to skip, and no repeated key (so relaying can
    never amplify or change a source's junk)."""
    return len(data) <= RELAY_MAX_BYTES and obj.keys() <= FAP_KEYS and _keys_unique(data, obj)


def _keys_unique(data: bytes | bytearray | memoryview, obj: Mapping[str, Any]) -> bool:
    """True when neither the message map nor its ``f`` map repeats a key.

    msgpack leaves repeated keys undefined: this library keeps the last, other decoders may
    keep the first or refuse the document. Bytes relayed to viewers must mean one frame to
    every decoder, so a message with a repeated key is decoded (last wins, like every other
    message) but never relayed as it came. Repeats only shrink the parsed maps, so comparing
    the entry counts in the map headers with the parsed sizes finds them (≈ 1.7 µs).
    """
    reader = msgpack.Unpacker(raw=False, strict_map_key=False)
    reader.feed(data)
    entries = reader.read_map_header()
    if entries != len(obj):
        return False
    for _ in range(entries):
        if reader.unpack() == _W.values:
            return bool(reader.read_map_header() == len(obj[_W.values]))
        reader.skip()
    return False


# --- the fast encoders -----------------------------------------------------------------------
# The hub encodes a ``fap`` message per frame for every compact-viewer face. fast_fap_bytes()
# writes the same bytes as packb(fap_to_wire(frame)) without building the ``f`` dict: msgpack
# serialises a map as its header followed by key, value, key, value..., which is exactly the
# body of an array of those items, so it packs one flat list and splices the two map headers
# into the array's body; numpy sorts the values into ints and floats without a Python step per
# FAP. Frames it is not sure about (values beyond ±2^50, fields of unexpected types: only a
# frame mutated after validation can have them) go to the general encoder.

_PACKED_KEY: Final = {key: msgpack.packb(key) for key in _W.keys}
"""Each key of the ``fap`` map as msgpack writes it."""

_PREFIX: Final = _PACKED_KEY[_W.type_key] + msgpack.packb(_W.type_name) + _PACKED_KEY[_W.number]
"""``"type": "fap", "n":``, the start of the map in either key order."""

_REQUIRED: Final = 3
"""Entries every ``fap`` map has: type, the frame number and the values."""

_LOW_LEVEL_MASK: Final = b"\x01" * _COUNT
"""``mask[_LOW:].tobytes()`` of a frame that carries every low-level FAP."""

_FAP_KEY_ARRAY: Final = np.arange(_W.low_level.start, _W.low_level.stop)
_FAP_KEY_ARRAY.flags.writeable = False

_VECTOR_MIN: Final = 16
"""From this many FAPs on, numpy's whole-array steps beat a Python loop over the values."""

_HEAD_ITEMS: Final = (_W.type_key, _W.type_name, _W.number, None, _W.values)
"""What fast_fap_bytes() packs before the ``f`` entries, the frame number left blank."""

_FULL_FAP_ITEMS: Final[tuple[Any, ...]] = (
    *_HEAD_ITEMS,
    *(item for n in _W.low_level for item in (n, None)),
)
"""What fast_fap_bytes() packs for a frame of every low-level FAP, n and the values blank."""

_MAP_HEADERS: Final = tuple(
    bytes([0x80 | n]) if n < 16 else b"\xde" + n.to_bytes(2, "big") for n in range(NUM_FAPS + 1)
)
"""msgpack map header of n entries (fixmap, then map 16)."""

_ENCODE_NORM2_LIMIT: Final = 2.0**100
"""Below this sum of squares every value is < 2^51, so an integral one converts to int64."""

_VALUES_OFFSET: Final = len(_PREFIX) + len(_PACKED_KEY[_W.values])
"""Bytes of "type", "fap", "n" and "f" in msgpack: the body offset of ``f``, plus n's size."""


def _uint_size(number: int) -> int:
    """Bytes msgpack uses for a non-negative int."""
    if number < 0x80:
        return 1
    if number < 0x100:
        return 2
    if number < 0x10000:
        return 3
    return 5 if number < 0x100000000 else 9


def _encodable(frame: FapFrame) -> bool:
    """The frame's fields are of the types and shapes validation leaves them in."""
    number, values, mask = frame.number, frame.values, frame.mask
    return (
        type(number) is int
        and 0 <= number <= MAX_FRAME_NUMBER
        and type(values) is np.ndarray
        and type(mask) is np.ndarray
        and values.dtype is _F32
        and mask.dtype is _BOOL
        and values.shape == (NUM_FAPS,)
        and mask.shape == (NUM_FAPS,)
    )


def _wire_numbers(chosen: NDArray[np.float32]) -> list[Any] | None:
    """The values to pack, integral ones as ints; None for values beyond ±2^50 (or NaN)."""
    if len(chosen) < _VECTOR_MIN:  # numpy's fixed costs exceed a few Python steps
        return [int(v) if v.is_integer() else v for v in chosen.tolist()]
    wide = chosen.astype(np.float64)  # exact, and its squares cannot overflow
    if not np.dot(wide, wide) < _ENCODE_NORM2_LIMIT:  # NaN and inf fail too
        return None
    integral = np.trunc(wide) == wide
    whole = np.count_nonzero(integral)
    if whole == len(chosen):  # .fap replays: integers only
        return list(wide.astype(np.int64).tolist())
    if whole == 0:  # trackers: float32 values only
        return list(wide.tolist())
    # integral values travel as ints (1-3 bytes instead of 9)
    mixed = wide.astype(object)
    np.copyto(mixed, wide.astype(np.int64), casting="unsafe", where=integral)
    return list(mixed.tolist())


def fast_fap_bytes(frame: FapFrame) -> bytes | None:
    """``packb(fap_to_wire(frame))`` for a frame as validation left it, else None."""
    if not _encodable(frame):
        return None
    number, low = frame.number, frame.mask[_LOW:]
    full = low.tobytes() == _LOW_LEVEL_MASK
    chosen = frame.values[_LOW:] if full else frame.values[_LOW:][low]
    numbers = _wire_numbers(chosen)
    if numbers is None:
        return None
    count = len(chosen)
    if full:
        items = list(_FULL_FAP_ITEMS)  # the keys are in place already
    else:
        items = [None] * (len(_HEAD_ITEMS) + 2 * count)
        items[: len(_HEAD_ITEMS)] = _HEAD_ITEMS
        items[len(_HEAD_ITEMS) :: 2] = _FAP_KEY_ARRAY[low].tolist()
    items[3] = number
    items[len(_HEAD_ITEMS) + 1 :: 2] = numbers
    fields = _REQUIRED
    if frame.timestamp is not None:
        items += (_W.timestamp, float(frame.timestamp))
        fields += 1
    if frame.viseme is not None:
        items += (_W.viseme, list(frame.viseme.fields()))
        fields += 1
    if frame.expression is not None:
        items += (_W.expression, list(frame.expression.fields()))
        fields += 1
    packed = memoryview(msgpack.packb(items))  # no bytes inside: use_bin_type is moot
    start = 1 if len(items) < 16 else 3  # the array header: fixarray or array 16
    split = start + _VALUES_OFFSET + _uint_size(number)
    return b"".join(
        (_MAP_HEADERS[fields], packed[start:split], _MAP_HEADERS[count], packed[split:])
    )


_F32_ENTRY: Final = np.dtype([("key", "u1"), ("tag", "u1"), ("value", ">f4")])
"""One ``f`` entry as msgpack writes a positive fixint key (3..68) and a float32 value."""
_MSGPACK_FLOAT32: Final = 0xCA


def encode_fap_f32(frame: FapFrame) -> bytes:
    """The ``fap`` message of a valid ``frame`` with every FAP value as a msgpack float32, its
    keys in :attr:`FapWireForm.relay_keys` order.

    A frame's values are float32, so float32 on the wire is exact: it decodes (with any msgpack
    decoder) to the same frame as :func:`protocol.wire.encode` writes, in 6 bytes per FAP
    instead of up to 10, and is built in a few whole-array steps — the server relays one per
    frame per compact face. ``frame`` must satisfy FapFrame's invariants (it is not checked).
    """
    index = np.flatnonzero(frame.mask[_LOW:])
    entries = np.empty(index.size, dtype=_F32_ENTRY)
    entries["key"] = index + _FIRST
    entries["tag"] = _MSGPACK_FLOAT32
    entries["value"] = frame.values[_LOW:][index]
    fields = _REQUIRED
    parts = [b"", _PREFIX, msgpack.packb(frame.number)]
    if frame.timestamp is not None:
        parts += (_PACKED_KEY[_W.timestamp], msgpack.packb(float(frame.timestamp)))
        fields += 1
    parts += (_PACKED_KEY[_W.values], _MAP_HEADERS[index.size], entries.tobytes())
    if frame.viseme is not None:
        parts += (_PACKED_KEY[_W.viseme], msgpack.packb(list(frame.viseme.fields())))
        fields += 1
    if frame.expression is not None:
        parts += (_PACKED_KEY[_W.expression], msgpack.packb(list(frame.expression.fields())))
        fields += 1
    parts[0] = _MAP_HEADERS[fields]
    return b"".join(parts)


__all__ = [
    "FAP_KEYS",
    "FAP_WIRE",
    "FapWireForm",
    "encode_fap_f32",
    "fap_from_wire",
    "fap_to_wire",
    "fast_fap_bytes",
    "fast_fap_message",
    "relayable",
]
