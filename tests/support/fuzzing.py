"""Fuzz cases for the live protocol fuzzer, and the oracle that says how each must end.

A case is a script of WebSocket messages for one connection. The oracle replays the same bytes
through the reference sans-I/O :class:`protocol.connection.ServerConnection` (the executable form
of PROTOCOL.md's state table and close codes) plus the server's few application rules (unknown
mesh → 1008, busy session → 1013, over-size → 1009), so a mutated message that happens to
stay valid is expected to be accepted, and a broken one to close with exactly its code.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from typing import Any, Final

import msgpack

from protocol.connection import ServerConnection
from protocol.errors import WireError
from protocol.frame import Expression, FapFrame, Viseme
from protocol.limits import MAX_CLIENT_MESSAGE
from protocol.messages import Bye, Codec, FapMessage, Role, SourceHello, ViewerHello
from protocol.wire import encode
from server.config import SESSION_NAME

ACCEPTED: Final = 0
"""Oracle verdict: the script is valid to the end (the fuzzer then says bye → 1000)."""

WEIRD_VALUES: Final[tuple[Any, ...]] = (
    None,
    True,
    False,
    0,
    -1,
    2**31,
    2**63 - 1,
    -(2**63),
    2**64 - 1,
    1e308,
    -1e308,
    math.nan,
    math.inf,
    -math.inf,
    "",
    "x" * 300,
    "\u00e9\u2603\U0001f600",
    "../../etc",
    "a\x00b",
    b"",
    b"\x00" * 40,
    [],
    [1, 2, 3, 4],
    [0] * 6,
    {},
    {"3": 1},
    {3: math.nan},
    {1: 5},
    {69: 5},
    {3: 2**21},
)

HUGE_HEADERS: Final[tuple[bytes, ...]] = (
    b"\xdd\x7f\xff\xff\xff",  # array32 announcing 2^31 - 1 elements
    b"\xdd\xff\xff\xff\xff",  # array32, 2^32 - 1
    b"\xdf\x80\x00\x00\x00",  # map32, 2^31 pairs
    b"\xdb\x80\x00\x00\x00",  # str32, 2 GiB
    b"\xc6\xff\xff\xff\xff",  # bin32, 4 GiB
    b"\xc9\x7f\xff\xff\xff\x05",  # ext32 (extensions are invalid anyway)
    b"\xdc\xff\xff",  # array16, 65535
    b"\xde\xff\xff",  # map16, 65535
)


@dataclass(frozen=True, slots=True)
class Case:
    """One connection's script: the endpoint, the messages (bytes or text) and a label."""

    endpoint: str  # "source" or "viewer"
    messages: tuple[bytes | str, ...]
    kind: str


def valid_frame(rng: random.Random, number: int) -> FapFrame:
    faps = {n: float(rng.randint(-800, 800)) for n in rng.sample(range(3, 69), rng.randint(0, 12))}
    viseme = (
        Viseme(rng.randint(0, 14), rng.randint(0, 14), rng.randint(0, 63))
        if rng.random() < 0.3
        else None
    )
    expression = (
        Expression(rng.randint(0, 6), rng.randint(0, 63), rng.randint(0, 6), rng.randint(0, 63))
        if rng.random() < 0.3
        else None
    )
    return FapFrame.from_mapping(
        faps, number=number, timestamp=rng.random() * 100, viseme=viseme, expression=expression
    )


def source_hello(session: str) -> bytes:
    return encode(SourceHello(session, 240.0))


def viewer_hello(session: str, rng: random.Random) -> bytes:
    codec = rng.choice(list(Codec))
    return encode(ViewerHello(session, "demo" if rng.random() < 0.5 else None, codec))


def mutate_bytes(rng: random.Random, data: bytes) -> bytes:
    """A byte-level mutation: flips, replacements, truncation, insertion, splices."""
    buf = bytearray(data)
    op = rng.randrange(8)
    if op == 0 and buf:  # flip 1..4 bits
        for _ in range(rng.randint(1, 4)):
            i = rng.randrange(len(buf))
            buf[i] ^= 1 << rng.randrange(8)
    elif op == 1 and buf:  # random byte values
        for _ in range(rng.randint(1, 3)):
            buf[rng.randrange(len(buf))] = rng.randrange(256)
    elif op == 2 and buf:  # truncate
        del buf[rng.randrange(len(buf)) :]
    elif op == 3:  # insert bytes
        i = rng.randint(0, len(buf))
        buf[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 4)))
    elif op == 4:  # trailing garbage
        buf += bytes(rng.randrange(256) for _ in range(rng.randint(1, 16)))
    elif op == 5 and buf:  # splice a huge-length header somewhere
        i = rng.randrange(len(buf))
        buf[i:i] = rng.choice(HUGE_HEADERS)
    elif op == 6 and len(buf) > 2:  # duplicate a slice
        i = rng.randrange(len(buf) - 1)
        j = rng.randint(i + 1, len(buf))
        buf[j:j] = buf[i:j]
    else:  # swap two bytes
        if len(buf) > 1:
            i, j = rng.randrange(len(buf)), rng.randrange(len(buf))
            buf[i], buf[j] = buf[j], buf[i]
    return bytes(buf)


def mutate_fields(rng: random.Random, data: bytes) -> bytes:
    """A structural mutation: a field gets a wrong type or value, goes missing, or is added."""
    obj: dict[Any, Any] = msgpack.unpackb(data, strict_map_key=False)
    op = rng.randrange(5)
    keys = list(obj)
    if op == 0 and keys:
        obj[rng.choice(keys)] = rng.choice(WEIRD_VALUES)
    elif op == 1 and keys:
        del obj[rng.choice(keys)]
    elif op == 2:
        obj[rng.choice(["extra", "", "\u2603", 7, b"k"])] = rng.choice(WEIRD_VALUES)
    elif op == 3:
        obj["type"] = rng.choice(
            ["welcome", "mesh_info", "delta", "status", "error", "operator", "nope", "", "HELLO"]
        )
    else:
        obj["v"] = rng.choice([0, 2, -1, "1", 1.0, None])
    return bytes(msgpack.packb(obj, use_bin_type=rng.random() < 0.8))


def random_bytes(rng: random.Random) -> bytes:
    size = rng.choice([0, 1, 2, 5, 17, 100, 1000, rng.randrange(4096)])
    return bytes(rng.randrange(256) for _ in range(size))


def make_case(rng: random.Random, index: int, *, max_valid: int) -> Case:
    """A random fuzz case (see the module docstring)."""
    session = f"fz{index}x{rng.randrange(10**6)}"
    pick = rng.random()
    if pick < 0.12:
        return Case(rng.choice(["source", "viewer"]), (random_bytes(rng),), "random bytes")
    if pick < 0.30:  # a mutated hello as the first message
        if rng.random() < 0.5:
            hello, endpoint = source_hello(session), "source"
        else:
            hello, endpoint = viewer_hello(session, rng), "viewer"
        bad = mutate_bytes(rng, hello) if rng.random() < 0.5 else mutate_fields(rng, hello)
        return Case(endpoint, (bad,), "mutated hello")
    if pick < 0.40:  # the wrong state or role
        frame = encode(FapMessage(valid_frame(rng, 0)))
        options: list[tuple[str, tuple[bytes | str, ...], str]] = [
            ("source", (frame,), "fap before hello"),
            ("source", (source_hello(session), source_hello(session)), "second hello"),
            ("viewer", (viewer_hello(session, rng), viewer_hello(session, rng)), "second hello"),
            ("viewer", (source_hello(session),), "source hello on the viewer endpoint"),
            ("source", (viewer_hello(session, rng),), "viewer hello on the source endpoint"),
            ("viewer", (viewer_hello(session, rng), frame), "fap from a viewer"),
            ("source", (encode(Bye("early")),), "bye before hello"),
        ]
        endpoint, messages, kind = rng.choice(options)
        return Case(endpoint, messages, kind)
    if pick < 0.45:  # text frames
        endpoint = rng.choice(["source", "viewer"])
        first: tuple[bytes | str, ...] = ()
        if rng.random() < 0.5:
            first = (source_hello(session) if endpoint == "source" else viewer_hello(session, rng),)
        return Case(
            endpoint, (*first, rng.choice(["hello", "{}", "\u2603" * 50, ""])), "text frame"
        )
    if pick < 0.50:  # huge announced lengths
        prefix = rng.choice(HUGE_HEADERS)
        body = prefix + bytes(rng.randrange(256) for _ in range(rng.randrange(64)))
        return Case(rng.choice(["source", "viewer"]), (body,), "huge length header")
    # a valid source session with fuzzed frames
    script: list[bytes | str] = [source_hello(session)]
    for n in range(rng.randint(0, max_valid)):
        script.append(encode(FapMessage(valid_frame(rng, n))))
    last = encode(FapMessage(valid_frame(rng, len(script))))
    if rng.random() < 0.5:
        script.append(mutate_bytes(rng, last))
    else:
        script.append(mutate_fields(rng, last))
    return Case("source", tuple(script), "mutated frame")


def oracle(case: Case) -> tuple[int, int]:
    """(expected close code or ACCEPTED, how many messages the server reads before deciding).

    Application rules beyond the connection object: a session id must also be a safe file name
    (``server.config.SESSION_NAME``, 1007); a viewer asking for a mesh other than the demo face
    is refused with 1008; a source may find its session busy (1013, accepted too by
    the fuzzer as the one legitimate alternative to ``welcome``).
    """
    conn = ServerConnection(Role.SOURCE if case.endpoint == "source" else Role.VIEWER)
    for i, message in enumerate(case.messages):
        if isinstance(message, str):
            if len(message.encode()) > MAX_CLIENT_MESSAGE:
                return 1009, i + 1
            try:
                conn.receive_text(message)
            except WireError as exc:
                return int(exc.close_code), i + 1
            continue
        if len(message) > MAX_CLIENT_MESSAGE:
            return 1009, i + 1
        try:
            conn.receive_data(message)
        except WireError as exc:
            return int(exc.close_code), i + 1
        for event in conn.events_received():
            if isinstance(event, SourceHello | ViewerHello) and not SESSION_NAME.match(
                event.session
            ):
                return 1007, i + 1  # a protocol id the server refuses: no leading '.', '-', '_'
            if isinstance(event, ViewerHello) and event.mesh not in (None, "demo"):
                return 1008, i + 1
            if isinstance(event, Bye):
                return 1000, i + 1
    return ACCEPTED, len(case.messages)
