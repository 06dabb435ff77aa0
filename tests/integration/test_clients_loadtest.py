"""A small load test against the real server produces a complete JSON report and a plot."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from client.errors import ClientError
from client.load.config import LoadtestConfig, check_loopback
from client.load.histogram import LatencyHistogram, percentile_from_histogram
from tests.support.live_server import ServerProcess

STEP_KEYS = {
    "viewers",
    "connected",
    "failed",
    "fps_median",
    "fps_p5",
    "latency_ms",
    "latency_basis",
    "gaps",
    "gaps_per_viewer",
    "bytes_per_frame",
    "workers",
    "generator_cpu",
    "server",
    "held",
}


def test_small_loadtest_reports_every_figure(dev_server: ServerProcess, tmp_path: Path) -> None:
    report_path = tmp_path / "load.json"
    plot_path = tmp_path / "load.png"
    code = "import sys; from server.cli.main import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            code,
            "loadtest",
            "--url",
            dev_server.ws,
            "--session",
            "clients-load",
            "--viewers",
            "20",
            "--seconds",
            "3",
            "--processes",
            "2",
            "--json",
            str(report_path),
            "--plot",
            str(plot_path),
        ],
        capture_output=True,
        text=True,
        timeout=90,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-3000:] + "\n".join(dev_server.log[-30:])
    assert "connected" in proc.stderr  # the live progress lines
    report = json.loads(report_path.read_text())
    assert report["kind"] == "facecast-loadtest/1"
    assert report["criterion"]["fps_median_min"] == 29.5
    (step,) = report["steps"]
    assert set(step) >= STEP_KEYS
    assert step["viewers"] == 20
    assert step["connected"] == 20
    assert len(step["workers"]) == 2
    assert sum(w["viewers"] for w in step["workers"]) == 20
    # The loadtest's own synthetic source drives this session at 30 fps.
    assert 20.0 < step["fps_median"] < 32.0
    assert step["latency_basis"] == "source"
    p50, p99 = step["latency_ms"]["p50"], step["latency_ms"]["p99"]
    assert p50 is not None
    assert 0 < p50 <= p99
    assert step["bytes_per_frame"] > 0
    assert step["generator_cpu"]["parent_mean"] is not None
    assert step["server"]["rss_mib_max"] is None or step["server"]["rss_mib_max"] > 10
    assert plot_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_loadtest_refuses_non_loopback_hosts() -> None:
    check_loopback("ws://127.0.0.1:1")
    check_loopback("ws://[::1]:1")
    for url in ("ws://example.com:8765", "ws://10.0.0.1:8765", "ws://0.0.0.0:1"):
        with pytest.raises(ClientError, match=r"only 127\.0\.0\.1"):
            LoadtestConfig(url=url)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"steps": (6000,)}, "viewer counts"),
        ({"seconds": 601.0}, "seconds"),
        ({"processes": 1, "steps": (3000,)}, "per process"),
    ],
)
def test_loadtest_bounds(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ClientError, match=match):
        LoadtestConfig(url=None, **kwargs)  # type: ignore[arg-type]


def test_latency_histogram_percentiles() -> None:
    hist = LatencyHistogram()
    samples = np.linspace(0.001, 0.1, 1000)
    for s in samples:
        hist.add(float(s))
    for q in (50, 95, 99):
        value = percentile_from_histogram(hist.counts, q)
        assert value is not None
        assert value == pytest.approx(float(np.percentile(samples, q)), rel=0.05)
    assert percentile_from_histogram(np.zeros(10), 50) is None
