"""``facecast bench messages``: µs per wire message on the relay's hot path (JSON).

The server decodes one ``fap`` message per frame per source, and encodes per frame one ``fap``
message per compact-viewer face and one ``delta`` message per codec (PROTOCOL.md §3.3, §3.5).
Each row of the report times one of those over ``--frames`` different seeded frames (the fast
paths' costs depend a little on the values):

* ``source_fap_full_int`` — all 66 low-level FAPs as integers (a replayed ``.fap`` file), with
  viseme, expression and timestamp;
* ``source_fap_full_float`` — all 66 as float32 values and a timestamp (a video tracker);
* ``source_fap_partial_int`` — 40 integer FAPs and a timestamp (most ``.fap`` files in the
  real-data corpus animate 40-48 FAPs);
* ``source_fap_sparse`` — 10 integer FAPs (jaw and lips) and a timestamp;
* ``compact_fap`` — what the hub sends a compact viewer for the full-int frames when it has no
  source bytes to forward (built-in demo, frames from another node): the frame unfolded, every
  value as float32. A live source's frames are forwarded as received (``FapMessage.wire``),
  which costs no encode at all;
* ``delta_q16z`` — ``delta`` messages with the demo face's q16z payloads for those frames.

Per row: mean message bytes; ``decode_us`` (bytes → message, :func:`protocol.wire.decode`);
``encode_us`` (message → bytes); ``build_encode_us`` (validate a new message from its parts,
then encode it: what the hub pays per frame); for source frames ``receive_us``
(:meth:`ServerConnection.receive_data` + ``events_received()``, what the WebSocket reader
calls). A figure is the median over ``--repeat`` passes of the mean µs per call over
``--iterations`` calls; every pass is listed. The machine is shared: compare figures taken in
the same run (or in runs close together).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

GOAL_DECODE_US = 8.0
"""Budget for decoding a source ``fap`` (≥ 400 sessions × 30 fps per core, ≤ 83 µs all-in)."""

GOAL_COMPACT_ENCODE_US = 5.0
"""Budget for encoding a compact viewer's ``fap`` (per frame and face)."""

SPARSE_FAPS = (3, 4, 5, 6, 7, 12, 13, 16, 17, 18)
"""Jaw, lip and lip-corner FAPs: what a lips-only source sends."""

SEED = 20_240_611
LOW_LEVEL = range(3, 69)


def register_bench(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "messages", help="hot-path wire messages: decode/encode µs per message (JSON)"
    )
    parser.add_argument("--iterations", type=int, default=20_000, help="calls per timing pass")
    parser.add_argument("--repeat", type=int, default=5, help="timing passes (median is kept)")
    parser.add_argument("--frames", type=int, default=64, help="different frames per row")
    parser.add_argument("--quick", action="store_true", help="CI-sized run")
    parser.add_argument("--json", metavar="OUT", help="also write the report to OUT")
    parser.set_defaults(func=_handler)


def _handler(args: argparse.Namespace) -> int:
    from server.cli.bench import write_report

    write_report(run(args), args.json)
    return 0


# --- inputs --------------------------------------------------------------------------------
def _source_frames(count: int) -> dict[str, list[Any]]:
    """``count`` seeded frames of each source kind, numbered and timed like a 25 fps stream."""
    from protocol.frame import Expression, FapFrame, Viseme

    rng = np.random.default_rng(SEED)
    rows: dict[str, list[Any]] = {
        "source_fap_full_int": [],
        "source_fap_full_float": [],
        "source_fap_partial_int": [],
        "source_fap_sparse": [],
    }
    partial = sorted(rng.choice(LOW_LEVEL, 40, replace=False).tolist())
    for i in range(count):
        number, timestamp = 100_000 + i, 4000.0 + i / 25
        # .fap files carry integers of a few hundred FAPU at most (see the real-data corpus)
        ints = dict(zip(LOW_LEVEL, rng.integers(-400, 400, 66).astype(float).tolist(), strict=True))
        floats = dict(zip(LOW_LEVEL, rng.normal(0, 150, 66).tolist(), strict=True))
        viseme = Viseme(int(rng.integers(15)), int(rng.integers(15)), int(rng.integers(64)))
        expression = Expression(int(rng.integers(7)), int(rng.integers(64)))
        rows["source_fap_full_int"].append(
            FapFrame.from_mapping(
                ints, viseme=viseme, expression=expression, number=number, timestamp=timestamp
            )
        )
        rows["source_fap_full_float"].append(
            FapFrame.from_mapping(floats, number=number, timestamp=timestamp)
        )
        rows["source_fap_partial_int"].append(
            FapFrame.from_mapping({n: ints[n] for n in partial}, number=number, timestamp=timestamp)
        )
        rows["source_fap_sparse"].append(
            FapFrame.from_mapping(
                {n: ints[n] for n in SPARSE_FAPS}, number=number, timestamp=timestamp
            )
        )
    return rows


def _viewer_frames(sources: Sequence[Any]) -> tuple[list[Any], list[bytes], float]:
    """The compact-viewer frames and q16z payloads of the demo face for ``sources``.

    Compact viewers get the frames themselves (they fold FAP 1/2 in with the operator's
    profiles), so the frames are the sources'; the payloads are the face's deformation.
    """
    from protocol.codecs import DeltaEncoder, step_for
    from protocol.messages import Codec
    from server.core.face import Face

    face = Face.demo()
    step = step_for(face.bbox_diagonal)
    encoder = DeltaEncoder(Codec.Q16Z, face.vertex_count, step)
    payloads = [encoder.encode(face.deform(source)) for source in sources]
    return list(sources), payloads, step


# --- timing --------------------------------------------------------------------------------
def _time_us(
    fn: Callable[[Any], object], items: Sequence[Any], iterations: int, repeat: int
) -> dict[str, Any]:
    """Median (and every pass) of the mean µs per ``fn(item)``, cycling through ``items``."""
    rounds = max(1, math.ceil(iterations / len(items)))
    calls = rounds * len(items)
    runs = []
    for _ in range(repeat):
        started = time.perf_counter_ns()
        for _ in range(rounds):
            for item in items:
                fn(item)
        runs.append((time.perf_counter_ns() - started) / calls / 1000.0)
    return {"median": round(statistics.median(runs), 3), "runs": [round(r, 3) for r in runs]}


def _receiver() -> Callable[[bytes], object]:
    """``receive_data`` + ``events_received`` of a server connection open to a source."""
    from protocol.connection import ServerConnection
    from protocol.messages import SourceHello
    from protocol.wire import encode

    conn = ServerConnection("source")
    conn.receive_data(encode(SourceHello("bench", 30.0)))
    conn.events_received()

    def receive(data: bytes) -> object:
        conn.receive_data(data)
        return conn.events_received()

    return receive


def _encode(msg: Any) -> bytes:
    from protocol.wire import encode

    return encode(msg)


def _encode_f32(msg: Any) -> bytes:
    from protocol.fap_wire import encode_fap_f32

    return encode_fap_f32(msg.frame)


def _row(
    messages: Sequence[Any],
    build: Callable[[Any], Any],
    iterations: int,
    repeat: int,
    *,
    receive: bool,
    encoder: Callable[[Any], bytes] | None = None,
) -> dict[str, Any]:
    """Timings of one message kind; ``build`` makes a validated message from one of them;
    ``encoder`` replaces :func:`protocol.wire.encode` (the hub's own encoder of a kind)."""
    from protocol.wire import decode

    encode = encoder or _encode
    encoded = [encode(m) for m in messages]
    for msg, data in zip(messages, encoded, strict=True):
        if decode(data) != msg:  # the figures mean nothing if the round trip is wrong
            raise AssertionError(f"decode(encode(msg)) != msg for {type(msg).__name__}")
    row: dict[str, Any] = {"bytes": round(statistics.mean(len(d) for d in encoded), 1)}
    row["decode_us"] = _time_us(decode, encoded, iterations, repeat)
    row["encode_us"] = _time_us(encode, messages, iterations, repeat)
    row["build_encode_us"] = _time_us(lambda m: encode(build(m)), messages, iterations, repeat)
    if receive:
        row["receive_us"] = _time_us(_receiver(), encoded, iterations, repeat)
    return row


def check_args(args: argparse.Namespace) -> None:
    """Raise :class:`~server.errors.BenchError` unless every count is at least 1."""
    from server.errors import BenchError

    for option in ("iterations", "repeat", "frames"):
        value = getattr(args, option)
        if value < 1:
            raise BenchError(f"--{option} {value}: must be at least 1")


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Time decode/encode of every hot-path message kind; returns the JSON-ready report."""
    from protocol.messages import Codec, DeltaFrame, FapMessage

    check_args(args)
    quick = bool(getattr(args, "quick", False))
    iterations = min(args.iterations, 2_000) if quick else args.iterations
    repeat = min(args.repeat, 3) if quick else args.repeat
    count = min(args.frames, 16) if quick else args.frames
    print(
        f"messages bench: {iterations} calls × {repeat} passes per figure, {count} frames each",
        file=sys.stderr,
    )

    sources = _source_frames(count)
    compact, payloads, step = _viewer_frames(sources["source_fap_full_int"])

    def fap(msg: Any) -> Any:
        return FapMessage(msg.frame)

    def delta(msg: Any) -> Any:
        return DeltaFrame(msg.number, msg.source_time, msg.server_time, msg.codec, msg.payload)

    rows: dict[str, Any] = {}
    kinds: list[tuple[str, list[Any], Callable[[Any], Any], bool, Any]] = [
        (name, [FapMessage(f) for f in frames], fap, True, None) for name, frames in sources.items()
    ]
    kinds.append(("compact_fap", [FapMessage(f) for f in compact], fap, False, _encode_f32))
    server_time = 1_765_600_000.25
    deltas = [
        DeltaFrame(f.number, f.timestamp, server_time + i / 25, Codec.Q16Z, p)
        for i, (f, p) in enumerate(zip(compact, payloads, strict=True))
    ]
    kinds.append(("delta_q16z", deltas, delta, False, None))
    for name, messages, build, receive, encoder in kinds:
        rows[name] = row = _row(
            messages, build, iterations, repeat, receive=receive, encoder=encoder
        )
        print(
            f"  {name:<22} {row['bytes']:>7.1f} B  decode {row['decode_us']['median']:>6.2f} µs"
            f"  encode {row['encode_us']['median']:>6.2f} µs"
            f"  build+encode {row['build_encode_us']['median']:>6.2f} µs",
            file=sys.stderr,
        )

    decode_worst = max(
        rows[name]["decode_us"]["median"]
        for name in ("source_fap_full_int", "source_fap_full_float")
    )
    compact_encode = rows["compact_fap"]["encode_us"]["median"]
    return {
        "iterations": iterations,
        "repeat": repeat,
        "frames": count,
        "statistic": "median over passes of the mean µs per call",
        "delta_step": step,
        "messages": rows,
        "goals": {
            "source_fap_decode_us": GOAL_DECODE_US,
            "compact_fap_encode_us": GOAL_COMPACT_ENCODE_US,
            "source_fap_decode_meets_goal": bool(decode_worst <= GOAL_DECODE_US),
            "compact_fap_encode_meets_goal": bool(compact_encode <= GOAL_COMPACT_ENCODE_US),
        },
    }
