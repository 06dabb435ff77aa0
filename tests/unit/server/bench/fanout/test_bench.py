"""A tiny end-to-end run of facecast bench fanout reports every figure."""

from __future__ import annotations

import argparse
from typing import Any

import pytest

from server.bench.fanout.bench import register_bench, run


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
