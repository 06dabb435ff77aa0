"""``--record DIR`` under load, and a graceful shutdown that closes viewers with 1001."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import psutil

from protocol.fapfile.reader import read_fap
from protocol.messages import Codec
from tests.support.live_server import close_code, collect_deltas, frame, send_frames, source, viewer


async def test_recording_holds_every_accepted_frame_and_shutdown_closes_1001(
    spawn: Any, tmp_path: Path
) -> None:
    record = tmp_path / "rec"
    server = spawn("--record", str(record))
    session = "rec"
    count = 150
    async with (
        viewer(server, session, Codec.F32) as (v1, _),
        viewer(server, session, Codec.Q16Z) as (v2, _),
        viewer(server, session, compact=True) as (v3, _),
    ):
        async with source(server, session, fps=100) as src:
            await asyncio.gather(
                send_frames(src, range(1, count + 1), fps=100),
                collect_deltas(v1, count),
                collect_deltas(v2, count),
            )
        async with httpx.AsyncClient(base_url=server.base, trust_env=False) as http:
            snap = (await http.get(f"/api/sessions/{session}")).json()
            # The writer thread may still be a few frames behind the socket.
            recorded = f'facecast_recorded_frames_total{{session="{session}"}} {count}.0'
            for _ in range(50):
                if recorded in (await http.get("/metrics")).text:
                    break
                await asyncio.sleep(0.05)
            else:
                raise AssertionError(f"recorder did not report {count} frames")
        accepted = snap["frames_in"]
        assert accepted == count
        assert snap["frames_rate_dropped"] == 0
        # Normal shutdown while viewers and a source are connected: each is closed with 1001.
        async with source(server, "still-live") as live:
            codes = asyncio.gather(
                close_code(v1, 15), close_code(v2, 15), close_code(v3, 15), close_code(live, 15)
            )
            exit_code = await asyncio.to_thread(server.stop)
            assert list(await codes) == [1001, 1001, 1001, 1001]
    assert exit_code == 0, "\n".join(server.log[-20:])

    (fap_path,) = record.glob("rec-*.fap")
    fap = read_fap(fap_path.read_bytes(), str(fap_path))
    assert len(fap.frames) == accepted
    assert fap.header.declared_frames == accepted
    assert fap.header.fps == 100
    for i, got in enumerate(fap.frames):
        sent = frame(i + 1)
        assert got.as_mapping() == {k: float(round(v)) for k, v in sent.as_mapping().items()}
    sidecar = [json.loads(line) for line in fap_path.with_suffix(".jsonl").read_text().splitlines()]
    assert [row["i"] for row in sidecar] == list(range(accepted))
    assert [row["n"] for row in sidecar] == list(range(1, count + 1))
    arrivals = np.array([row["t_arr"] for row in sidecar])
    assert np.all(np.diff(arrivals) >= 0)
    assert all(row["t_src"] is not None for row in sidecar)


def _open_recordings(server: Any, folder: Path) -> list[str]:
    assert server.proc is not None
    return [
        f.path
        for f in psutil.Process(server.proc.pid).open_files()
        if Path(f.path).parent == folder
    ]


async def test_a_recording_is_finished_when_its_source_leaves(spawn: Any, tmp_path: Path) -> None:
    # Each source connection gets its own file, final (header frame count, files closed) as
    # soon as it leaves: a long-running server used to keep two descriptors per session name
    # ever recorded, until it ran out, and every header said 0 frames until shutdown.
    record = tmp_path / "rec"
    server = spawn("--record", str(record))
    seen: set[Path] = set()
    for fps, count in ((50, 12), (25, 7)):
        async with source(server, "again", fps=fps) as src:
            await send_frames(src, range(1, count + 1), fps=fps)
        for _ in range(100):  # the writer thread finishes it just after the source left
            new = set(record.glob("again-*.fap")) - seen
            fap = read_fap(next(iter(new)).read_bytes(), "new") if len(new) == 1 else None
            finished = fap is not None and fap.header.declared_frames == count
            if finished and not _open_recordings(server, record):
                break
            await asyncio.sleep(0.05)
        else:
            raise AssertionError(f"recording of {count} frames at {fps} fps not finished")
        assert fap is not None
        assert fap.header.fps == fps
        assert len(fap.frames) == count
        seen |= new
    assert len(list(record.glob("again-*.fap"))) == 2
    assert len(list(record.glob("again-*.jsonl"))) == 2
    assert server.stop() == 0
