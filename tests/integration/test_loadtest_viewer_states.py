"""Against the real server (127.0.0.1): a healthy step has every viewer connected to the end.

The counterpart of ``tests/unit/client/load/test_worker.py``, where a fake server drops and stalls
viewers: here nobody misbehaves, so the stall detector must not count anyone as ended early,
and delivered fps over the whole window must still read about 30.
"""

from __future__ import annotations

import asyncio

import pytest

from client.load.config import LoadtestConfig
from client.load.runner import run_loadtest
from tests.support.live_server import ServerProcess


@pytest.mark.timeout(120)
def test_healthy_step_counts_every_viewer_as_receiving(dev_server: ServerProcess) -> None:
    cfg = LoadtestConfig(
        url=dev_server.ws,
        session="loadtest-states",
        steps=(6,),
        seconds=2.0,
        processes=1,
        warmup=0.5,
    )
    lines: list[str] = []
    report = asyncio.run(run_loadtest(cfg, lines.append))
    (step,) = report["steps"]
    assert step["connected"] == step["ever_connected"] == 6, step["workers"]
    assert (step["ended_early"], step["dropped_connections"], step["stalled"]) == (0, 0, 0)
    assert step["failed"] == 0
    assert 25.0 < step["fps_median"] < 32.0
    assert step["fps_min"] > 25.0
    assert report["criterion"]["connected_means"].startswith("still connected and receiving")
    summary = [line for line in lines if "receiving at the end" in line]
    assert summary, lines
    assert "6/6 viewers receiving at the end;" in summary[-1]
    assert "ended early" not in summary[-1]
