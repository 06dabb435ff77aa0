"""The servers ``facecast bench fanout`` measures, and the frames it feeds them.

* :class:`FacecastProcess`: ``facecast serve`` on 127.0.0.1, port 0, as a child process;
* :class:`RawProcess`: the raw ``websockets`` ``broadcast()`` reference
  (:mod:`server.bench.fanout.raw`) in a ``spawn`` process;
* :func:`demo_wire_frames`: the demo animation's FAP frames; :func:`capture_payloads`: the
  payload facecast sends for each of them, which the raw reference then sends too;
* :func:`ten_k_face`: the demo face subdivided to 10,000 vertices for the session steps.
"""

from __future__ import annotations

import asyncio
import contextlib
import multiprocessing as mp
import os
import queue as queue_module
import re
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from server.bench.child import spawn_logged, stop_gracefully
from server.bench.fanout.plan import (
    CAPTURE_CYCLES,
    CAPTURE_FPS,
    FPS,
    HOST,
    SERVER_START_TIMEOUT,
    TEN_K,
)

_URL_RE = re.compile(r"http://127\.0\.0\.1:(\d+)/")


def facecast_command() -> list[str]:
    """``facecast`` next to this interpreter (a venv's console script), else
    ``-m server.cli.main``."""
    script = Path(sys.executable).with_name("facecast")
    return [str(script)] if script.exists() else [sys.executable, "-m", "server.cli.main"]


@dataclass
class FacecastProcess:
    """``facecast serve --host 127.0.0.1 --port 0 ...`` as a child process."""

    extra: Sequence[str]
    proc: subprocess.Popen[str] | None = None
    port: int = 0
    log: list[str] = field(default_factory=list)

    def start(self, timeout: float = SERVER_START_TIMEOUT) -> None:
        cmd = [*facecast_command(), "serve", "--host", HOST, "--port", "0", *self.extra]
        # Every load-generator connection comes from 127.0.0.1: lift the per-address cap.
        env = {**os.environ, "FACECAST_MAX_CONNECTIONS_PER_HOST": "0"}

        def serving(line: str) -> bool:
            match = _URL_RE.search(line)
            if match:
                self.port = int(match.group(1))
            return match is not None

        self.proc = spawn_logged(
            cmd, env, log=self.log, ready=serving, timeout=timeout, name="facecast-serve-log"
        )
        if not self.port:
            self.stop()
            tail = "\n".join(self.log[-20:])
            raise RuntimeError(f"facecast serve did not start within {timeout:g} s:\n{tail}")

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def stop(self) -> None:
        stop_gracefully(self.proc, 15.0)


@dataclass
class RawProcess:
    """The raw ``broadcast()`` reference (:mod:`server.bench.fanout.raw`) in a spawn process."""

    payloads: list[bytes]
    codec: str
    relay: bool = False
    """True: the sessions reference (:func:`server.bench.fanout.raw.raw_relay_main`)."""
    proc: Any = None
    stop_event: Any = None
    port: int = 0

    def start(self, max_seconds: float) -> None:
        from server.bench.fanout.raw import raw_relay_main, raw_server_main

        ctx = mp.get_context("spawn")
        out = ctx.Queue()
        self.stop_event = ctx.Event()
        self.proc = ctx.Process(
            target=raw_relay_main if self.relay else raw_server_main,
            args=(self.payloads, self.codec, FPS, out, self.stop_event, max_seconds),
            name="raw-broadcast",
            daemon=True,
        )
        self.proc.start()
        try:
            msg = out.get(timeout=30.0)
        except queue_module.Empty:
            self.stop()
            raise RuntimeError("the raw broadcast() server did not report its port") from None
        if msg.get("kind") != "port":
            self.stop()
            raise RuntimeError(f"the raw broadcast() server failed: {msg.get('error')}")
        self.port = int(msg["port"])

    @property
    def pid(self) -> int:
        return int(self.proc.pid)

    def stop(self) -> None:
        if self.proc is None:
            return
        self.stop_event.set()
        self.proc.join(10.0)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(5.0)


def demo_wire_frames(count: int = 360) -> tuple[dict[str, Any], ...]:
    """The built-in demo animation (12 s at 30 fps) as ``fap`` wire maps without ``n``/``t``."""
    from protocol.messages import FapMessage
    from protocol.wire import to_wire
    from server.hub.demo_source import DemoAnimation

    animation = DemoAnimation(FPS)
    frames = []
    for i in range(count):
        wire = to_wire(FapMessage(animation.frame(i)))
        wire.pop("n", None)
        wire.pop("t", None)
        frames.append(wire)
    return tuple(frames)


def ten_k_face(directory: Path, vertices: int = TEN_K) -> tuple[Path, Path, int]:
    """The demo face subdivided to ``vertices`` vertices, as ``face10k.ply`` + FDP JSON.

    Two full midpoint subdivisions (468 → 6,990 vertices), then a third over the faces nearest
    the centre, as many as reach ``vertices``. Subdivision appends vertices, so the demo FDP's
    vertex indices (and rigid parts) are unchanged. Returns (mesh, fdp, vertex count).
    """
    import trimesh
    import trimesh.remesh

    from server.core.demo.face import demo_fdp, demo_mesh
    from server.core.fdp.model import save_fdp

    subdivide: Callable[..., tuple[Any, Any]] = trimesh.remesh.subdivide
    mesh = demo_mesh()
    fdp = demo_fdp(mesh)
    v, f = mesh.vertices, mesh.faces
    while True:
        nv, nf = subdivide(v, f)
        if len(nv) > vertices:
            break
        v, f = nv, nf
    centroids = v[f].mean(axis=1)
    order = np.argsort(np.linalg.norm(centroids - centroids.mean(axis=0), axis=1))
    lo, hi = 0, len(f)
    while lo < hi:  # the fewest faces whose subdivision reaches the target
        k = (lo + hi) // 2
        if len(subdivide(v, f, face_index=order[:k])[0]) < vertices:
            lo = k + 1
        else:
            hi = k
    v, f = subdivide(v, f, face_index=order[:lo])
    directory.mkdir(parents=True, exist_ok=True)
    mesh_path = directory / "face10k.ply"
    fdp_path = directory / "face10k.fdp.json"
    trimesh.Trimesh(v, f, process=False).export(mesh_path)
    save_fdp(fdp, fdp_path)
    return mesh_path, fdp_path, len(v)


async def capture_payloads(
    port: int, session: str, frames: Sequence[dict[str, Any]], codec: str
) -> tuple[list[bytes], float]:
    """The payload (``d``) facecast sends for each frame of the cycle ``frames``, in its order.

    A source publishes ``frames`` cycled (at :data:`CAPTURE_FPS`, at most
    :data:`CAPTURE_CYCLES` cycles) and one viewer keeps each delta's payload by its frame
    number modulo ``len(frames)``, until every frame of the cycle has one; a viewer that is
    sent frame ``n`` of a source cycling ``frames`` from 0 gets ``payloads[n % len(frames)]``.

    Returns (payloads, one per frame of ``frames``; the mean bytes of the whole delta messages
    over the cycle).
    """
    import msgpack
    from websockets.asyncio.client import connect
    from websockets.typing import Subprotocol

    from protocol.limits import SUBPROTOCOL
    from protocol.messages import Codec, DeltaFrame, SourceHello, ViewerHello
    from protocol.wire import decode, encode

    base = f"ws://{HOST}:{port}"
    proto = [Subprotocol(SUBPROTOCOL)]
    cycle = len(frames)
    payloads: dict[int, bytes] = {}
    sizes: dict[int, int] = {}
    published = asyncio.Event()
    async with asyncio.timeout(10.0 + CAPTURE_CYCLES * cycle / CAPTURE_FPS):
        async with (
            connect(f"{base}/ws/source", subprotocols=proto, compression=None) as source,
            connect(f"{base}/ws/viewer", subprotocols=proto, compression=None) as viewer,
        ):
            await source.send(encode(SourceHello(session, CAPTURE_FPS)))
            await source.recv()  # welcome
            await viewer.send(encode(ViewerHello(session, codec=Codec(codec))))

            async def publish() -> None:
                start = time.monotonic()
                for n in range(CAPTURE_CYCLES * cycle):
                    wire = dict(frames[n % cycle], n=n, t=time.time())
                    await source.send(msgpack.packb(wire, use_bin_type=True))
                    await asyncio.sleep(max(0.0, start + (n + 1) / CAPTURE_FPS - time.monotonic()))
                published.set()

            sender = asyncio.create_task(publish())
            try:
                while len(payloads) < cycle:
                    # once the source is done, the last frames are due within a second
                    wait = 1.0 if published.is_set() else None
                    try:
                        async with asyncio.timeout(wait):
                            data = await viewer.recv()
                    except TimeoutError:
                        break
                    assert isinstance(data, bytes)
                    msg = decode(data)
                    if isinstance(msg, DeltaFrame):
                        k = msg.number % cycle
                        payloads.setdefault(k, msg.payload)
                        sizes.setdefault(k, len(data))
            finally:
                sender.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await sender
    if len(payloads) < cycle:
        raise RuntimeError(
            f"facecast delivered only {len(payloads)} of the {cycle} frames of the demo cycle "
            f"to the recording viewer in {CAPTURE_CYCLES} cycles; is the machine overloaded?"
        )
    return [payloads[k] for k in range(cycle)], float(np.mean(list(sizes.values())))
