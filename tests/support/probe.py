"""A well-behaved load probe, run as its own process: one paced source and N viewers.

``python -m tests.support.probe --ws ws://127.0.0.1:PORT --session S --viewers N --seconds T``

The probe runs in a separate process so that whatever the test process does to the server
(fuzzing, flooding, stalling) does not also starve the measuring client of CPU: the figure is
the server's, not the test's. It prints ``ready`` once the source is welcomed and every viewer
has its ``mesh_info``, then, after ``--seconds``, one JSON line with what each viewer received.

Delivery is measured by frame number: the source numbers its frames 0, 1, 2, ... at exactly
``--fps`` (monotonic deadlines), so a viewer's fraction of the numbers in the measured window,
times the source rate, is the frame rate it actually got. Frames of the first ``--warmup``
seconds and the last half second (still in flight) are not counted.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import json
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import msgpack
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed

from protocol.frame import FapFrame
from protocol.limits import SUBPROTOCOL
from protocol.messages import Codec, FapMessage, SourceHello, ViewerHello
from protocol.wire import encode

TAIL_SECONDS = 0.5
"""Frames sent this close to the end may still be in flight; they are not counted."""

LATE_FRAMES = 3
"""A frame the probe's own source sent more than this many frame periods behind schedule was
delayed by CPU contention on the test machine; it is excluded from the delivery figures."""


@dataclass
class ViewerLog:
    """Frame numbers one viewer received, and how its connection ended."""

    numbers: list[int] = field(default_factory=list)
    arrivals: list[float] = field(default_factory=list)
    """time.monotonic() when each of ``numbers`` arrived."""
    close_code: int | None = None
    error: str | None = None


def _connect(url: str) -> Any:
    return connect(
        url,
        subprotocols=[SUBPROTOCOL],  # type: ignore[list-item]
        compression=None,
        proxy=None,
        max_size=64 * 1024 * 1024,
        open_timeout=20,
    )


async def _count(ws: ClientConnection, log: ViewerLog, stop_box: list[float]) -> None:
    while True:
        left = stop_box[0] - time.monotonic()
        if left <= 0:
            return
        try:
            # wake at least every half second: a "stop" line may move the stop time earlier
            data = await asyncio.wait_for(ws.recv(), min(left, 0.5))
        except TimeoutError:
            continue
        if isinstance(data, bytes):
            msg = msgpack.unpackb(data, strict_map_key=False)
            if msg.get("type") == "delta":
                log.numbers.append(int(msg["n"]))
                log.arrivals.append(time.monotonic())


def _frame(number: int) -> FapFrame:
    # Values change every frame so that no layer could ever dedupe frames.
    return FapFrame.from_mapping(
        {3: float(50 + number % 300), 19: float(number % 200), 49: float(40 * (number % 50))},
        number=number,
        timestamp=time.time(),
    )


async def _source(
    url: str,
    session: str,
    fps: float,
    stop_box: list[float],
    out: dict[str, Any],
    welcomed: asyncio.Event,
) -> None:
    async with _connect(f"{url}/ws/source") as ws:
        await ws.send(encode(SourceHello(session, fps)))
        while True:
            data = await asyncio.wait_for(ws.recv(), 20)
            if isinstance(data, bytes) and msgpack.unpackb(data).get("type") == "welcome":
                break
        welcomed.set()
        out["start"] = start = time.monotonic()
        n = 0
        late: list[int] = []
        out["late"] = late
        try:
            while time.monotonic() < stop_box[0]:
                # A frame sent this late was starved by the test machine, not by the server:
                # it leaves with the backlog in one burst, and the server rightly skips stale
                # frames of a burst (its inbox keeps 4). Such frames are not held against it.
                if time.monotonic() - (start + n / fps) > LATE_FRAMES / fps:
                    late.append(n)
                await ws.send(encode(FapMessage(_frame(n))))
                n += 1
                out["sent"] = n
                delay = start + n / fps - time.monotonic()
                if delay > 0:
                    await asyncio.sleep(delay)
        except ConnectionClosed as exc:
            out["close_code"] = exc.rcvd.code if exc.rcvd is not None else None
        out["elapsed"] = time.monotonic() - start


def max_gap_ms(log: ViewerLog, first: int, last: int, late: set[int]) -> float:
    """The longest wait between two frames one viewer received in the window, milliseconds;
    waits across a frame the probe's own source sent late are not the server's, and skipped."""
    pairs = sorted(
        (n, t) for n, t in zip(log.numbers, log.arrivals, strict=True) if first <= n <= last
    )
    worst = 0.0
    for (n0, t0), (n1, t1) in itertools.pairwise(pairs):
        if not any(n in late for n in range(n0, n1 + 1)):
            worst = max(worst, t1 - t0)
    return round(worst * 1e3, 1)


def _summary(
    logs: list[ViewerLog], source: dict[str, Any], fps: float, warmup: float
) -> dict[str, Any]:
    sent = int(source.get("sent", 0))
    elapsed = float(source.get("elapsed", 0.0)) or 1e-9
    first = round(warmup * fps)
    last = sent - 1 - round(TAIL_SECONDS * fps)
    late = {n for n in source.get("late", []) if first <= n <= last}
    window = max(0, last - first + 1 - len(late))
    per_viewer: list[dict[str, Any]] = []
    buckets = max(1, window // max(1, round(fps)))
    series_hits = [0] * buckets
    series_total = [0] * buckets
    size = max(1, window // buckets)
    for log in logs:
        got = {n for n in log.numbers if first <= n <= last and n not in late}
        fraction = len(got) / window if window else 0.0
        per_viewer.append(
            {
                "received": len(log.numbers),
                "fraction": round(fraction, 5),
                "fps": round(fraction * sent / elapsed, 3),
                "max_gap_ms": max_gap_ms(log, first, last, late),
                "close_code": log.close_code,
                "error": log.error,
            }
        )
        for b in range(buckets):
            lo = first + b * size
            hi = last if b == buckets - 1 else lo + size - 1
            series_total[b] += hi - lo + 1 - sum(1 for n in late if lo <= n <= hi)
            series_hits[b] += sum(1 for n in got if lo <= n <= hi)
    fps_list = sorted(float(v["fps"]) for v in per_viewer)
    return {
        "sent": sent,
        "source_fps": round(sent / elapsed, 3),
        "source_close_code": source.get("close_code"),
        "window": [first, last],
        "source_late": len(late),
        "viewers": per_viewer,
        "min_fps": fps_list[0] if fps_list else 0.0,
        "max_gap_ms": max((float(v["max_gap_ms"]) for v in per_viewer), default=0.0),
        "median_fps": fps_list[len(fps_list) // 2] if fps_list else 0.0,
        # delivered fraction per second of the window, all viewers pooled (decay check)
        "series": [
            round(h / t, 5) if t else 0.0 for h, t in zip(series_hits, series_total, strict=True)
        ],
    }


async def run(args: argparse.Namespace) -> dict[str, Any]:
    logs = [ViewerLog() for _ in range(args.viewers)]
    readies = [asyncio.Event() for _ in logs]
    stop_box = [math.inf]  # the run has not started until this is a real time
    # Viewers first (their stop time is set once everyone is in), then the source.
    tasks = []
    for i, log in enumerate(logs):
        tasks.append(asyncio.create_task(_viewer(args, log, readies[i], stop_box)))
        if i % 25 == 24:
            await asyncio.sleep(0.05)  # do not hit the server with hundreds of handshakes at once
    await asyncio.gather(*(r.wait() for r in readies))
    stop_box[0] = time.monotonic() + args.seconds
    loop = asyncio.get_running_loop()

    def watch_stdin() -> None:
        # "stop" on stdin ends the run early (the test is done); EOF alone does not, so that
        # a probe started by hand with stdin from /dev/null still runs its --seconds.
        for line in sys.stdin:
            if line.strip() == "stop":
                loop.call_soon_threadsafe(stop_box.__setitem__, 0, time.monotonic())
                return

    threading.Thread(target=watch_stdin, daemon=True).start()
    source: dict[str, Any] = {}
    welcomed = asyncio.Event()
    source_task = asyncio.create_task(
        _source(args.ws, args.session, args.fps, stop_box, source, welcomed)
    )
    await asyncio.wait(
        {source_task, asyncio.create_task(welcomed.wait())}, return_when=asyncio.FIRST_COMPLETED
    )
    print("ready", flush=True)
    await source_task
    await asyncio.gather(*tasks)
    return _summary(logs, source, args.fps, args.warmup)


async def _viewer(
    args: argparse.Namespace, log: ViewerLog, ready: asyncio.Event, stop_box: list[float]
) -> None:
    # The stop time is only known once every viewer is in: read it through the box.
    try:
        async with _connect(f"{args.ws}/ws/viewer") as ws:
            await ws.send(encode(ViewerHello(args.session, None, Codec(args.codec))))
            while True:
                data = await asyncio.wait_for(ws.recv(), 20)
                if isinstance(data, bytes) and msgpack.unpackb(data).get("type") == "mesh_info":
                    break
            ready.set()
            while stop_box[0] == math.inf:
                # not started yet: keep reading (and discarding) so the socket never backs up
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(ws.recv(), 0.05)
            await _count(ws, log, stop_box)
    except ConnectionClosed as exc:
        log.close_code = exc.rcvd.code if exc.rcvd is not None else None
    except (OSError, TimeoutError) as exc:
        log.error = f"{type(exc).__name__}: {exc}"
    finally:
        ready.set()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="probe", description=__doc__)
    parser.add_argument("--ws", required=True, help="ws://host:port of the server")
    parser.add_argument("--session", default="probe")
    parser.add_argument("--viewers", type=int, default=1)
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--warmup", type=float, default=1.0)
    parser.add_argument("--codec", default="q16z", choices=[c.value for c in Codec])
    args = parser.parse_args(argv)
    result = asyncio.run(run(args))
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
