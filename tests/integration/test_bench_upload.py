"""``facecast bench upload``: its smallest real run (three servers, one tiny upload each), the
report's structure, and the helpers that turn samples into figures. No timing asserts: the
figures are the benchmark's to report, not the test's to judge."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from server.bench.upload import bench as bench_upload
from server.bench.upload.bench import ratios, summarise
from server.bench.upload.rounds import NUDGE, BigFace, _gaps, big_face
from server.bench.upload.servers import BenchServer
from server.cli import bench as cli_bench
from server.core.mesh import load_mesh

FIGURES = (
    "loop_lag_max_ms",
    "loop_lag_p99_ms",
    "frame_gap_max_ms",
    "frame_gap_p99_ms",
    "ready_s",
)


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="facecast")
    cli_bench.register(parser.add_subparsers(dest="command"))
    return parser.parse_args(argv)


def test_bench_upload_runs_every_mode_to_ready(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "upload.json"
    args = _parse(
        [
            "bench",
            "upload",
            "--quick",
            "--vertices",
            "1000",
            "--baseline",
            "0.3",
            "--json",
            str(out),
        ]
    )
    assert args.func(args) == 0
    report: dict[str, Any] = json.loads(out.read_text(encoding="utf-8"))
    assert json.loads(capsys.readouterr().out) == report  # stdout carries the same report

    assert report["all_ready"] is True
    assert report["config"]["rounds"] == 1
    assert report["config"]["modes"] == {
        "thread": {"weights_processes": 0, "weights_standby": False},
        "process": {"weights_processes": 1, "weights_standby": False},
        "standby": {"weights_processes": 1, "weights_standby": True},
    }
    assert report["face"]["vertices"] >= 1000
    for mode in ("thread", "process", "standby"):
        summary = report["modes"][mode]["summary"]
        assert summary["uploads"] == summary["ready"] == 1
        for name in FIGURES:
            assert len(summary[name]["rounds"]) == 1
            assert summary[name]["median"] is not None
            assert summary[name]["median"] >= 0
        (row,) = report["modes"][mode]["rounds"]
        assert row["state"] == "ready"
        assert row["error"] is None
        assert row["vertex_count"] == report["face"]["vertices"]
        assert row["loop_lag_ms"]["n"] > 0
        assert row["frame_gap_ms"]["n"] > 0
        assert set(row["machine"]) == {
            "busy_cores",
            "server_cores",
            "bench_client_cores",
            "other_processes_cores",
            "steal_cores",
        }
        assert len(row["loop_lag_ms"]["worst"]) == min(3, row["loop_lag_ms"]["n"])
        assert report["server_loop_lag_max_ms"][mode] is not None
        assert report["modes"][mode]["warmup"]["state"] == "ready"
    # The modes took their own paths: only a child reports the "parse" stage.
    rounds = {mode: report["modes"][mode]["rounds"][0] for mode in report["modes"]}
    assert "parse" in rounds["process"]["stages"]  # (a warm standby parses between polls)
    assert "parse" not in rounds["thread"]["stages"]
    assert len({row["face_id"] for row in rounds.values()}) == 3
    for key in ("ratios_process_over_thread", "ratios_standby_over_thread"):
        assert set(report[key]) == set(FIGURES)
        assert all(v is None or v > 0 for v in report[key].values())


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["--vertices", "10"], "--vertices 10: must be 468..500000"),
        (["--rounds", "0"], "--rounds 0: must be 1..20"),
        (["--baseline", "0"], "--baseline 0: must be 0.2..30 seconds"),
    ],
)
def test_out_of_range_options_are_one_error_line(
    argv: list[str], expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from server.cli.main import main

    assert main(["bench", "upload", *argv]) == 1
    errors = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert errors == [f"facecast bench upload: error: {expected}"]


def test_every_upload_is_a_new_mesh_of_the_same_face(tmp_path: Path) -> None:
    face = big_face(800, tmp_path)
    assert isinstance(face, BigFace)
    meshes = []
    for n in range(2):
        path = tmp_path / f"face{n}.obj"
        path.write_bytes(face.obj(n))
        meshes.append(load_mesh(path))
    a, b = meshes
    assert a.vertices.shape == (face.vertices, 3)
    assert a.faces.shape == (face.triangles, 3)
    np.testing.assert_array_equal(a.faces, b.faces)
    np.testing.assert_array_equal(a.vertices[1:], b.vertices[1:])
    assert b.vertices[0, 0] - a.vertices[0, 0] == pytest.approx(NUDGE, rel=1e-3)


def test_gaps_summary_and_ratios() -> None:
    frames = [0.0, 0.033, 0.066, 0.2, 0.233, 1.0]
    gaps = _gaps(frames, 0.05, 0.3)
    assert gaps == pytest.approx([0.033, 0.134, 0.033])

    def row(lag: float, gap: float, ready: float | None) -> dict[str, Any]:
        stats = {"max": lag, "p99": lag / 2}
        return {
            "state": "ready" if ready is not None else "failed",
            "loop_lag_ms": stats,
            "frame_gap_ms": {"max": gap, "p99": gap / 2},
            "ready_s": ready,
            "baseline": {"loop_lag_ms": stats, "frame_gap_ms": {"max": gap}},
        }

    thread = summarise([row(40.0, 80.0, 1.0), row(60.0, 70.0, 1.2), row(50.0, 90.0, None)])
    process = summarise([row(10.0, 40.0, 3.0), row(5.0, 36.0, 3.2)])
    assert thread["uploads"] == 3
    assert thread["ready"] == 2
    assert thread["loop_lag_max_ms"] == {"median": 50.0, "rounds": [40.0, 60.0, 50.0]}
    assert thread["ready_s"]["median"] == 1.1  # a failed upload has no time to ready
    r = ratios(thread, process)
    assert r["loop_lag_max_ms"] == pytest.approx(7.5 / 50.0, abs=1e-3)
    assert r["frame_gap_max_ms"] == pytest.approx(38.0 / 80.0, abs=1e-3)
    assert r["ready_s"] == pytest.approx(3.1 / 1.1, abs=1e-3)


def test_every_server_stops_when_the_run_fails(monkeypatch: pytest.MonkeyPatch) -> None:
    started: list[BenchServer] = []
    start = BenchServer.start

    def recording_start(self: BenchServer, timeout: float = 60.0) -> None:
        started.append(self)
        start(self, timeout)

    async def failing_round(*args: Any, **kwargs: Any) -> dict[str, Any]:
        raise RuntimeError("the viewer fell over")

    monkeypatch.setattr(BenchServer, "start", recording_start)
    monkeypatch.setattr(bench_upload, "upload_round", failing_round)
    with pytest.raises(RuntimeError, match="the viewer fell over"):
        bench_upload.run(_parse(["bench", "upload", "--vertices", "600"]))
    assert [s.mode for s in sorted(started, key=lambda s: s.mode)] == [
        "process",
        "standby",
        "thread",
    ]
    for server in started:
        assert server.proc is not None
        assert server.proc.returncode == 0  # stopped by SIGINT, not killed
        assert not server.directory.exists()  # the run's temporary folder is gone
