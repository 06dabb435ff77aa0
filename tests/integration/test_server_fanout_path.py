"""The direct-write fan-out on a real server: counters, order and peers that vanish mid-stream.

Frames go straight from the fan-out to idle viewers and through the mailbox only for busy
ones; either way every message must be counted once (per viewer ``sent``, the session's
``frames_out`` and ``facecast_frames_out_total``), arrive in order, and a viewer whose socket
disappears between two frames must not disturb the others.
"""

from __future__ import annotations

import asyncio
import re

import httpx

from protocol.messages import Codec
from tests.support.live_server import ServerProcess, collect_deltas, send_frames, source, viewer


def frames_out_metric(text: str, session: str) -> float:
    match = re.search(rf'^facecast_frames_out_total{{session="{session}"}} (\S+)$', text, re.M)
    assert match is not None, f"facecast_frames_out_total missing for {session}"
    return float(match.group(1))


async def test_counters_match_what_viewers_received(dev_server: ServerProcess) -> None:
    session = "direct-counters"
    numbers = range(1, 61)
    async with (
        httpx.AsyncClient(base_url=dev_server.base, trust_env=False, timeout=10) as http,
        viewer(dev_server, session, Codec.Q16Z) as (v1, _),
        viewer(dev_server, session, Codec.Q16Z) as (v2, _),
        viewer(dev_server, session, Codec.F32) as (v3, _),
        source(dev_server, session, fps=60) as src,
    ):
        results = await asyncio.gather(
            collect_deltas(v1, numbers[-1]),
            collect_deltas(v2, numbers[-1]),
            collect_deltas(v3, numbers[-1]),
            send_frames(src, numbers, fps=30),
        )
        await asyncio.sleep(0.2)
        snap = (await http.get(f"/api/sessions/{session}")).json()
        metrics = (await http.get("/metrics")).text
    received = 0
    for deltas, _statuses in results[:3]:
        got = [d.number for d in deltas]
        assert got == sorted(set(got)), "frames out of order or repeated"
        assert got[-1] == numbers[-1]
        received += len(got)
    sent = sum(v["sent"] for v in snap["viewers"])
    # Every message counted once, whichever path it took, and nothing counted that was not sent.
    assert sent == received == snap["frames_out"]
    # uvicorn with facecast's protocol class: idle viewers get the pre-framed bytes directly.
    assert 0 < snap["frames_direct"] <= snap["frames_out"]
    assert frames_out_metric(metrics, session) == float(snap["frames_out"])
    assert f'facecast_latency_seconds_count{{session="{session}"}}' in metrics


async def test_viewer_vanishing_mid_stream_does_not_disturb_the_others(
    dev_server: ServerProcess,
) -> None:
    session = "direct-vanish"
    numbers = range(1, 91)
    async with (
        viewer(dev_server, session, Codec.Q16Z) as (keeper, _),
        source(dev_server, session, fps=60) as src,
    ):
        sender = asyncio.create_task(send_frames(src, numbers, fps=30))
        collector = asyncio.create_task(collect_deltas(keeper, numbers[-1]))
        for _ in range(3):
            async with viewer(dev_server, session, Codec.Q16Z) as (leaver, _):
                await leaver.recv()
                # Drop the TCP connection without a closing handshake, between two frames.
                leaver.transport.abort()
            await asyncio.sleep(0.15)
        await sender
        deltas, _ = await collector
    got = [d.number for d in deltas]
    assert got == list(range(got[0], numbers[-1] + 1)), "the remaining viewer saw a gap"
