"""Fan-out on a real server: order, late joiners, slow viewers, source loss and resume."""

from __future__ import annotations

import asyncio
import socket
import time

import httpx
import numpy as np

from protocol.codecs import decode_deltas
from protocol.compact_operator import CompactOperator
from protocol.messages import Codec, DeltaFrame, FapMessage, Status
from protocol.wire import encode
from tests.support.live_server import (
    ServerProcess,
    collect_deltas,
    demo_face,
    f32,
    frame,
    recv_until,
    send_frames,
    source,
    viewer,
)


async def test_every_viewer_receives_every_frame_in_order(dev_server: ServerProcess) -> None:
    session = "order"
    numbers = range(1, 41)
    async with (
        viewer(dev_server, session, Codec.F32) as (v1, info),
        viewer(dev_server, session, Codec.F32) as (v2, _),
        viewer(dev_server, session, Codec.Q16Z) as (v3, info3),
        viewer(dev_server, session, compact=True) as (v4, info4),
        source(dev_server, session, fps=60) as src,
    ):
        assert info.mesh == "demo"
        assert info.vertices > 400
        assert info4.compact
        operator = await recv_until(v4, CompactOperator)
        assert operator.vertices == info4.vertices

        async def compact_numbers() -> list[int]:
            got: list[int] = []
            while not got or got[-1] < numbers[-1]:
                msg = await recv_until(v4, FapMessage)
                got.append(msg.frame.number)
            return got

        results = await asyncio.gather(
            collect_deltas(v1, numbers[-1]),
            collect_deltas(v2, numbers[-1]),
            collect_deltas(v3, numbers[-1]),
            compact_numbers(),
            send_frames(src, numbers, fps=40),
        )
    for deltas, _statuses in results[:3]:
        assert [d.number for d in deltas] == list(numbers)
    assert results[3] == list(numbers)

    # The payload is the real deformation of the frame that was sent.
    face = demo_face()
    last = results[0][0][-1]
    expected = face.deform(frame(numbers[-1]))
    np.testing.assert_allclose(f32(last.payload, info.vertices), expected, atol=1e-5)
    assert float(np.abs(expected).max()) > 0
    # q16z decodes to the same pose within its step.
    q = results[2][0][-1]
    decoded = decode_deltas(Codec.Q16Z, q.payload, info3.vertices, info3.step)
    np.testing.assert_allclose(decoded, expected, atol=info3.step)
    # The same bytes object went to both f32 viewers: equal payloads, frame by frame.
    assert [d.payload for d in results[0][0]] == [d.payload for d in results[1][0]]


async def test_late_joiner_gets_the_current_pose_at_once(dev_server: ServerProcess) -> None:
    session = "late"
    async with source(dev_server, session, fps=30) as src:
        await send_frames(src, range(1, 6), fps=30)
        await asyncio.sleep(0.2)  # the source now holds still at frame 5
        started = time.monotonic()
        async with viewer(dev_server, session, Codec.F32) as (ws, info):
            first = await recv_until(ws, DeltaFrame, seconds=2.0)
            waited = time.monotonic() - started
        assert first.number == 5
        expected = demo_face().deform(frame(5))
        np.testing.assert_allclose(f32(first.payload, info.vertices), expected, atol=1e-5)
        assert waited < 2.0


async def test_source_loss_holds_the_pose_and_a_new_source_resumes(
    dev_server: ServerProcess,
) -> None:
    session = "resume"
    async with viewer(dev_server, session, Codec.F32) as (ws, _info):
        async with source(dev_server, session) as src:
            status = await recv_until(ws, Status)  # may be the initial "no source" one
            await send_frames(src, range(1, 11), fps=50)
            deltas, _ = await collect_deltas(ws, 10)
        # The source is gone: a status says so, and no new pose arrives.
        gone = await recv_until(ws, Status, seconds=3.0)
        while gone.source_present:
            gone = await recv_until(ws, Status, seconds=3.0)
        assert gone.source_present is False
        try:
            extra = await asyncio.wait_for(ws.recv(), 0.3)
        except TimeoutError:
            extra = None
        assert extra is None, "no frames while the source is away"
        async with httpx.AsyncClient(base_url=dev_server.base, trust_env=False) as http:
            snap = (await http.get(f"/api/sessions/{session}")).json()
        assert snap["source_present"] is False
        assert snap["latest_frame"] == 10

        async with source(dev_server, session) as src2:
            back = await recv_until(ws, Status, seconds=3.0)
            assert back.source_present is True
            await send_frames(src2, range(11, 21), fps=50)
            resumed, _ = await collect_deltas(ws, 20)
        assert status is not None
        assert [d.number for d in deltas] == list(range(1, 11))
        assert [d.number for d in resumed] == list(range(11, 21))


def _stalled_socket(port: int) -> socket.socket:
    """A client socket with a tiny receive buffer, so a viewer that stops reading stalls fast."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect(("127.0.0.1", port))
    return sock


async def test_a_stalled_viewer_does_not_slow_the_others(dev_server: ServerProcess) -> None:
    session = "stall"
    count = 240
    fps = 60.0
    async with (
        viewer(
            dev_server,
            session,
            Codec.F32,
            sock=_stalled_socket(dev_server.port),
            max_queue=1,
            close_timeout=0.5,
        ) as (stalled, _),
        viewer(dev_server, session, Codec.F32) as (fast1, _),
        viewer(dev_server, session, Codec.Q16) as (fast2, _),
        source(dev_server, session, fps=fps) as src,
    ):
        rss_before = dev_server.rss()
        started = time.monotonic()
        results = await asyncio.gather(
            collect_deltas(fast1, count, seconds=20),
            collect_deltas(fast2, count, seconds=20),
            send_frames(src, range(1, count + 1), fps=fps),
        )
        elapsed = time.monotonic() - started
        rss_after = dev_server.rss()
        async with httpx.AsyncClient(base_url=dev_server.base, trust_env=False) as http:
            snap = (await http.get(f"/api/sessions/{session}")).json()
        assert stalled.state.name == "OPEN"
    # The fast viewers kept pace with the source (4 s of frames), not with the stalled one:
    # in order, the last frame included, (nearly) nothing lost on a noisy 2-core machine.
    assert elapsed < count / fps + 2.0
    for deltas, _ in results[:2]:
        numbers = [d.number for d in deltas]
        assert numbers == sorted(set(numbers))
        assert numbers[-1] == count
        assert len(numbers) >= 0.9 * count
    by_sent = sorted(snap["viewers"], key=lambda v: v["sent"])
    slow, fast = by_sent[0], by_sent[1:]
    # The stalled one got what fits in the socket buffers, then its frames were replaced.
    assert slow["sent"] < count // 2
    assert slow["drops"] > count // 3
    assert all(v["drops"] < slow["drops"] // 4 for v in fast)
    assert snap["frames_in"] >= count
    # One frame slot per viewer: memory does not grow with the frames the stalled viewer missed.
    assert rss_after - rss_before < 20 * 1024 * 1024


async def test_fap_frames_from_a_viewer_are_refused(dev_server: ServerProcess) -> None:
    from tests.support.live_server import close_code

    async with viewer(dev_server, "no-publish", Codec.F32) as (ws, _):
        await ws.send(encode(FapMessage(frame(1))))
        assert await close_code(ws) == 1002


async def test_compact_viewers_get_the_sources_frame_and_fold_it_themselves(
    dev_server: ServerProcess,
) -> None:
    """The source's validated ``fap`` message reaches compact viewers byte for byte, FAP 1
    (viseme) and all; the operator carries the face's profiles and clamp flags, so the
    viewer's fold and ``A @ f`` equal the server's own deformation (PROTOCOL.md §7)."""
    from client.compact import CompactDeformer
    from protocol.frame import FapFrame, Viseme

    session = "compact-fold"
    sent = FapFrame.from_mapping({3: -200.0, 49: 3000.0}, viseme=Viseme(10, 0, 63), number=7)
    data = encode(FapMessage(sent))
    async with (
        viewer(dev_server, session, compact=True) as (ws, _),
        source(dev_server, session) as src,
    ):
        operator = await recv_until(ws, CompactOperator)
        await src.send(data)
        got = await recv_until(ws, FapMessage)
    assert got.wire == data  # relayed as sent, not re-encoded
    assert got.frame.number == 7
    assert got.frame.viseme == Viseme(10, 0, 63)
    assert operator.viseme_profiles is not None
    assert operator.unidirectional is not None
    face = demo_face()
    deformer = CompactDeformer(operator, face.neutral)
    vector = deformer.fap_vector(got.frame)
    assert vector[2] >= 0.0  # open_jaw is unidirectional: -200 plus the viseme, clamped
    np.testing.assert_allclose(deformer.deform(got.frame), face.deform(sent), atol=1e-4)
