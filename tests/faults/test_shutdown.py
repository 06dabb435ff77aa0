"""Shutdown under load: SIGTERM to a recording server with live sessions.

A source streams 30 fps into a recorded session with viewers attached, while an out-of-process
probe drives a second session with 20 more viewers. On SIGTERM every viewer and source must be
closed with 1001 (going away), the process must exit 0, and the recording must hold every frame
the server accepted: the frame numbers in its sidecar are exactly 0..R-1 (no gap, in order),
R >= what ``/api/sessions`` counted as accepted just before the signal, and the ``.fap`` header's
count is final (R frames, readable by ``protocol.fapfile.reader.read_fap`` with no FRAME_COUNT
warning).
"""

from __future__ import annotations

import asyncio
import json
import signal
import time
from pathlib import Path

import pytest
from websockets.exceptions import ConnectionClosed

from protocol.fapfile.reader import read_fap
from protocol.frame import FapFrame
from protocol.messages import (
    Codec,
    ErrorMessage,
    FapMessage,
    MeshInfo,
    SourceHello,
    ViewerHello,
    Welcome,
)
from protocol.wire import decode, encode
from tests.support.faults import Probe, Spawn, long_form, session_detail
from tests.support.live_server import ServerProcess, recv_until, ws_connect

SESSION = "rec"


def _value(n: int) -> float:
    return float(10 + n % 900)


async def _viewer(server: ServerProcess, codes: list[int | None]) -> None:
    try:
        async with ws_connect(f"{server.ws}/ws/viewer") as ws:
            await ws.send(encode(ViewerHello(SESSION, None, Codec.Q16Z)))
            await recv_until(ws, MeshInfo)
            while True:
                await asyncio.wait_for(ws.recv(), 30)
    except ConnectionClosed as exc:
        codes.append(exc.rcvd.code if exc.rcvd is not None else None)
    except TimeoutError:
        codes.append(-1)


async def _source(server: ServerProcess, state: dict[str, int | None]) -> None:
    try:
        async with ws_connect(f"{server.ws}/ws/source") as ws:
            await ws.send(encode(SourceHello(SESSION, 30.0)))
            await recv_until(ws, Welcome)
            start = time.monotonic()
            n = 0
            while n < 100_000:
                frame = FapFrame.from_mapping({3: _value(n), 19: 5.0}, number=n)
                await ws.send(encode(FapMessage(frame)))
                n += 1
                state["sent"] = n
                await asyncio.sleep(max(0.0, start + n / 30.0 - time.monotonic()))
    except ConnectionClosed as exc:
        state["code"] = exc.rcvd.code if exc.rcvd is not None else None


async def _shutdown_under_load(server: ServerProcess, record: Path, seconds: float) -> None:
    probe = Probe(server, "load", viewers=20, seconds=seconds + 30.0).start()
    try:
        codes: list[int | None] = []
        state: dict[str, int | None] = {"sent": 0, "code": None}
        viewers = [asyncio.create_task(_viewer(server, codes)) for _ in range(10)]
        source = asyncio.create_task(_source(server, state))
        await asyncio.sleep(seconds)
        accepted_before = (await asyncio.to_thread(session_detail, server, SESSION))["frames_in"]
        sent_at_signal = int(state["sent"] or 0)
        assert server.proc is not None
        server.proc.send_signal(signal.SIGTERM)
        await asyncio.wait_for(asyncio.gather(source, *viewers), 30)
        exit_code = await asyncio.to_thread(server.proc.wait, 30)
        result = await asyncio.to_thread(probe.result, 30)
    finally:
        probe.kill()

    sent = int(state["sent"] or 0)
    print(
        f"\nshutdown: sent {sent} ({sent_at_signal} at SIGTERM), accepted >= "
        f"{accepted_before}; viewer codes {sorted({str(c) for c in codes})}; probe viewer codes "
        f"{sorted({str(v['close_code']) for v in result['viewers']})}"
    )
    # uvicorn re-raises the signal it handled once shutdown is complete, so a graceful stop
    # exits "by SIGTERM" (systemd and Docker count that as clean); 0 is fine too
    assert exit_code in (0, -signal.SIGTERM), "\n".join(server.log[-30:])
    assert server.logged("Application shutdown complete"), "\n".join(server.log[-30:])
    assert state["code"] == 1001, state
    assert codes == [1001] * 10, codes
    assert all(v["close_code"] == 1001 for v in result["viewers"]), result["viewers"]
    assert result["source_close_code"] == 1001, result

    recorded = await asyncio.to_thread(_check_recordings, record, int(state["sent"] or 0))
    assert accepted_before <= recorded, f"accepted {accepted_before}, recorded {recorded}"
    print(f"recording: {recorded} frames; in flight at SIGTERM, not accepted: {sent - recorded}")


def _check_recordings(record: Path, sent: int) -> int:
    """Check both sessions' recordings; the number of frames recorded for SESSION."""
    faps = sorted(record.glob(f"{SESSION}-*.fap"))
    assert len(faps) == 1, sorted(p.name for p in record.iterdir())
    fap = read_fap(faps[0].read_text(encoding="utf-8"), str(faps[0]))
    with faps[0].with_suffix(".jsonl").open(encoding="utf-8") as sidecar:
        numbers = [json.loads(line)["n"] for line in sidecar]
    recorded = len(fap.frames)
    assert not fap.warnings, fap.warnings  # header count final, standard form
    assert fap.header.declared_frames == recorded
    assert numbers == list(range(recorded)), "recorded frames have gaps or are out of order"
    assert recorded <= sent
    for i, frame in enumerate(fap.frames):
        assert frame.get(3) == _value(i), f"frame {i} holds another frame's values"
    # the probe's session is recorded too, and complete
    loads = sorted(record.glob("load-*.fap"))
    assert len(loads) == 1
    load = read_fap(loads[0].read_text(encoding="utf-8"), str(loads[0]))
    assert not load.warnings
    assert load.header.declared_frames == len(load.frames) > 0
    return recorded


@pytest.mark.timeout(120)
async def test_sigterm_closes_everyone_with_1001_and_completes_recordings(
    spawn: Spawn, tmp_path: Path
) -> None:
    record = tmp_path / "rec"
    server = spawn("--record", str(record), env={"FACECAST_SOURCE_IDLE_TIMEOUT": "30"})
    await _shutdown_under_load(server, record, 3.0)


@long_form
@pytest.mark.slow
@pytest.mark.timeout(600)
async def test_sigterm_long_form(spawn: Spawn, tmp_path: Path) -> None:
    record = tmp_path / "rec"
    server = spawn("--record", str(record))
    await _shutdown_under_load(server, record, 120.0)


@pytest.mark.timeout(120)
async def test_a_second_ctrl_c_still_completes_the_recording(spawn: Spawn, tmp_path: Path) -> None:
    # Two SIGINTs make uvicorn skip the app's shutdown (where the recorder closes its files
    # and upload children stop) and log a CancelledError traceback; facecast runs it anyway,
    # bounded: the recording is complete and the log clean.
    record = tmp_path / "rec"
    server = spawn("--record", str(record))
    frames = 45
    async with ws_connect(f"{server.ws}/ws/source") as ws:
        await ws.send(encode(SourceHello(SESSION, 30.0)))
        await recv_until(ws, Welcome)
        for n in range(frames):
            frame = FapFrame.from_mapping({3: _value(n), 19: 5.0}, number=n)
            await ws.send(encode(FapMessage(frame)))
            await asyncio.sleep(1 / 30)
        for _ in range(100):
            detail = await asyncio.to_thread(session_detail, server, SESSION)
            if detail["frames_in"] >= frames:
                break
            await asyncio.sleep(0.05)
        assert detail["frames_in"] == frames
        assert server.proc is not None
        server.proc.send_signal(signal.SIGINT)
        await asyncio.sleep(0.05)
        server.proc.send_signal(signal.SIGINT)
        await asyncio.to_thread(server.proc.wait, 30)
    log = "\n".join(server.log)
    faps = sorted(record.glob(f"{SESSION}-*.fap"))
    assert len(faps) == 1, sorted(p.name for p in record.iterdir())
    fap = read_fap(faps[0].read_text(encoding="utf-8"), str(faps[0]))
    assert not fap.warnings, fap.warnings  # the header's count was made final
    assert len(fap.frames) == frames
    assert [f.get(3) for f in fap.frames] == [_value(n) for n in range(frames)]
    assert "Traceback" not in log, log[-3000:]
    assert server.logged("forced exit"), log[-3000:]


@pytest.mark.timeout(60)
async def test_connections_still_in_their_handshake_get_1001_and_an_error(spawn: Spawn) -> None:
    # Drain counted joined connections only: one that had not sent its hello yet was cut off
    # by uvicorn with 1012 and no error message, and a hello landing during the drain was
    # welcomed into a server that was going away.
    server = spawn()
    async with (
        ws_connect(f"{server.ws}/ws/source") as quiet_source,
        ws_connect(f"{server.ws}/ws/viewer") as quiet_viewer,
        ws_connect(f"{server.ws}/ws/viewer") as joined,
    ):
        await joined.send(encode(ViewerHello(SESSION, None, Codec.Q16Z)))
        await recv_until(joined, MeshInfo)
        assert server.proc is not None
        server.proc.send_signal(signal.SIGTERM)
        for ws in (quiet_source, quiet_viewer):
            error = decode(await asyncio.wait_for(ws.recv(), 10))
            assert isinstance(error, ErrorMessage)
            assert (error.code, error.message) == (1001, "server shutting down")
            with pytest.raises(ConnectionClosed) as closed:
                await asyncio.wait_for(ws.recv(), 10)
            assert closed.value.rcvd is not None
            assert closed.value.rcvd.code == 1001
    assert await asyncio.to_thread(server.proc.wait, 30) in (0, -signal.SIGTERM)
    assert server.logged("Application shutdown complete"), "\n".join(server.log[-30:])
