"""``facecast bench fanout``: the load client's framing, the inputs, and a tiny end-to-end run."""

from __future__ import annotations

import argparse
import asyncio
import struct
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest

from protocol.messages import FapMessage
from protocol.wire import decode
from server.bench.fanout import demo_wire_frames, register_bench, run, ten_k_face
from server.bench.fanout_worker import Shared, Viewer


class _Transport(asyncio.Transport):
    def __init__(self) -> None:
        super().__init__()
        self.written: list[bytes] = []
        self.closing = False

    def write(self, data: bytes | bytearray | memoryview) -> None:
        self.written.append(bytes(data))

    def is_closing(self) -> bool:
        return self.closing

    def close(self) -> None:
        self.closing = True


def _server_frame(opcode: int, payload: bytes, fin: bool = True) -> bytes:
    b0 = (0x80 if fin else 0) | opcode
    n = len(payload)
    if n < 126:
        return struct.pack("!BB", b0, n) + payload
    if n < 1 << 16:
        return struct.pack("!BBH", b0, 126, n) + payload
    return struct.pack("!BBQ", b0, 127, n) + payload


def _delta(n: int, t_src: float, size: int) -> bytes:
    return msgpack.packb(
        {
            "type": "delta",
            "n": n,
            "t_srv": t_src,
            "codec": "q16z",
            "t_src": t_src,
            "d": b"x" * size,
        },
        use_bin_type=True,
    )


async def test_viewer_parses_split_frames_counts_gaps_and_answers_pings() -> None:
    shared = Shared(window=[0.0, float("inf")])
    viewer = Viewer(shared, "127.0.0.1", 1, "s", None, "q16z")
    transport = _Transport()
    viewer.transport = transport
    viewer.open = True
    import time

    now = time.time()
    stream = b"".join(
        [
            _server_frame(0x2, _delta(1, now, 10)),  # 7-bit length
            _server_frame(0x9, b"hi"),  # ping
            _server_frame(0x2, _delta(2, now, 1000)),  # 16-bit length
            _server_frame(0x2, _delta(5, now, 70_000)),  # 64-bit length, gap of 2
        ]
    )
    fragmented = _delta(6, now, 50)
    stream += _server_frame(0x2, fragmented[:20], fin=False) + _server_frame(0x0, fragmented[20:])
    for i in range(0, len(stream), 777):  # arbitrary TCP segmentation
        viewer.data_received(stream[i : i + 777])
    assert viewer.frames == 4
    assert viewer.gaps == 2
    assert viewer.last_number == 6
    assert len(shared.latencies) == 4
    assert all(0.0 <= x < 5.0 for x in shared.latencies)
    assert not viewer.buf
    pong = transport.written[-1]
    assert pong[0] == 0x8A
    assert pong[1] == 0x80 | 2
    assert pong[6:] == b"hi"


async def test_viewer_counts_only_inside_the_window() -> None:
    shared = Shared(window=[0.0, 1.0])  # long over
    viewer = Viewer(shared, "127.0.0.1", 1, "s", None, "q16z")
    viewer.transport = _Transport()
    viewer.open = True
    viewer.data_received(_server_frame(0x2, _delta(1, 0.0, 10)))
    assert viewer.streaming
    assert viewer.frames == 0
    assert viewer.last_number == 1


def test_demo_wire_frames_are_valid_fap_messages() -> None:
    frames = demo_wire_frames(30)
    assert len(frames) == 30
    for n, wire in enumerate(frames):
        msg = decode(msgpack.packb(dict(wire, n=n, t=1.5), use_bin_type=True))
        assert isinstance(msg, FapMessage)
        assert msg.frame.number == n


def test_subdivided_face_keeps_the_demo_fdp(tmp_path: Path) -> None:
    from server.core.demo.face import demo_mesh
    from server.core.face import Face

    mesh_path, fdp_path, vertices = ten_k_face(tmp_path, vertices=2000)
    assert vertices == 2000
    face = Face.load(mesh_path, fdp_path)
    assert face.vertex_count == 2000
    demo = demo_mesh()
    # subdivision appends: the original vertices and the FDP's indices are untouched
    np.testing.assert_allclose(face.neutral[: len(demo.vertices)], demo.vertices, atol=1e-6)
    assert face.feature_point_vertex("2.1") < len(demo.vertices)


@pytest.mark.timeout(120)  # about 45 s; a loaded box is slower
def test_tiny_run_reports_every_figure() -> None:
    parser = argparse.ArgumentParser()
    register_bench(parser.add_subparsers(dest="bench"))
    args = parser.parse_args(
        [
            "fanout",
            "--quick",
            "--steps",
            "30",
            "--latency-viewers",
            "6",
            "--sessions",
            "2",
            "--seconds",
            "2",
            "--warmup",
            "0.5",
        ]
    )
    report: dict[str, Any] = run(args)
    # the raw reference plays every payload of the demo cycle, not a prefix of it
    assert report["payload"]["frames"] == report["payload"]["cycle_frames"] == 360
    cpu = report["cpu_per_frame"]
    assert cpu["facecast_us"] > 0
    assert cpu["raw_us"] > 0
    assert cpu["ratio"] == pytest.approx(cpu["facecast_us"] / cpu["raw_us"], rel=1e-2)
    row = cpu["per_step"][-1]
    # same payloads in the same phase: the same mean message size, to the window's alignment
    assert row["bytes_ratio"] == pytest.approx(1.0, abs=0.05)
    step = report["viewers_held_30fps"]["steps"][0]
    assert step["viewers"] == 30
    assert step["connected"] == 30
    assert step["fps_median"] > 20.0  # 30 fps nominal; generous for a loaded CI box
    assert step["server"]["cpu_resolution_s"] <= 0.01
    assert {"other_processes_cores", "steal_cores"} <= set(step["machine"])
    assert "source_late_ticks" in step
    assert "warnings" in step
    lat = report["latency_100"]
    assert lat["viewers"] == 6
    assert 0.0 < lat["p50"] <= lat["p99"]
    assert lat["raw"]["samples"] > 0
    assert lat["raw_basis"].startswith("source")
    by_codec = report["sessions_10k_per_core"]
    assert set(by_codec) == {"q16z", "compact"}
    sessions = by_codec["q16z"]
    assert sessions["vertices"] == 10_000
    assert sessions["per_core_extrapolated"] is True
    assert sessions["session_cap"] == 256
    assert sessions["steps"][0]["sessions"] == 2
    assert sessions["steps"][0]["bytes_per_frame"] > 1000
    compact = by_codec["compact"]
    row = compact["steps"][0]
    assert "machine" in row
    assert 0 < row["bytes_per_frame"] < 1000, "compact viewers get FAP frames, not deltas"
    # the plain relay reference ran beside it, on the same sessions
    assert row["raw_relay"]["server"]["cpu_s"] >= 0.0
    assert row["raw_relay"]["sessions_min_fps"] > 20.0
