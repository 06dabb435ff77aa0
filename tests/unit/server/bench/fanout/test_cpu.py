"""CPU figures: the server's rate over the window, other processes, and the per-process clock."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from typing import NamedTuple

import psutil
import pytest

from server.bench.fanout.cpu import CpuClock, Snapshot, machine_figures, server_figures
from tests.support.fanout import (
    T0,
    T1,
)


# --- CPU figures -----------------------------------------------------------------------------
def _snap(wall: float, **kw: float) -> Snapshot:
    base = dict.fromkeys(
        ("server", "server_user", "server_system", "busy", "steal", "driver", "bench"), 0.0
    )
    return Snapshot(wall=wall, **(base | kw))


def test_cpu_per_frame_is_the_servers_rate_over_the_window() -> None:
    cpu = CpuClock(os.getpid())
    a = _snap(T0 + 0.02, server=5.0, server_user=3.0, server_system=1.0)
    b = _snap(T1 + 0.08, server=6.0, server_user=3.6, server_system=1.4)
    fig = server_figures(a, b, 1000, (T0, T1), cpu)
    # 1 s of CPU in 10.06 s read; the window is 10 s: 0.994 s for its 1000 frames
    assert fig["cpu_us_per_frame"] == pytest.approx(1e6 * 1.0 / 10.06 * 10.0 / 1000, abs=0.01)
    assert fig["system_share"] == pytest.approx(0.4)
    assert fig["sampled_after_edges_ms"] == [20.0, 80.0]
    assert fig["cpu_clock"] == cpu.source


def test_other_processes_exclude_steal_and_this_benchmark() -> None:
    a = _snap(0.0)
    b = _snap(2.0, busy=3.0, steal=1.0, server=1.0, driver=0.2, bench=0.2)
    m = machine_figures(a, b, clients_cores=0.3)
    assert m["busy_cores"] == 1.5
    assert m["steal_cores"] == 0.5  # reported, never counted as other processes
    assert m["bench_cores"] == pytest.approx(0.5 + 0.1 + 0.1 + 0.3)
    assert m["other_processes_cores"] == pytest.approx(0.5)


def test_machine_busy_leaves_out_idle_iowait_steal_and_guest(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import server.bench.fanout.cpu as fanout_cpu

    class Times(NamedTuple):
        user: float
        nice: float
        system: float
        idle: float
        iowait: float
        irq: float
        softirq: float
        steal: float
        guest: float
        guest_nice: float

    # Linux counts guest time inside user already: 10 s of user includes the 3 s of guest
    fake = Times(10.0, 1.0, 2.0, 50.0, 5.0, 0.5, 0.5, 4.0, 3.0, 0.0)
    monkeypatch.setattr(psutil, "cpu_times", lambda: fake)
    assert fanout_cpu.machine_busy() == (14.0, 4.0)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux's process CPU clock")
def test_cpu_clock_reads_a_process_in_nanoseconds() -> None:
    mine = CpuClock(os.getpid())
    assert mine.source == "process-cpu-clock"
    assert mine.resolution_s <= 1e-6
    before = mine.seconds()
    middle = time.process_time()  # the same clock, read through this process's own id
    after = mine.seconds()
    assert before <= middle <= after

    busy = "import sys\nx = sum(range(3_000_000))\nprint('done', flush=True)\nsys.stdin.readline()"
    child = subprocess.Popen(
        [sys.executable, "-c", busy], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "done"  # now it waits: its CPU stays put
        theirs = CpuClock(child.pid)
        assert theirs.source == "process-cpu-clock"
        t = psutil.Process(child.pid).cpu_times()
        # psutil's ticks and the ns clock count the same runtime, to a tick or two
        assert theirs.seconds() == pytest.approx(t.user + t.system, abs=0.03)
        assert theirs.seconds() > 0.01  # it did run: the import and the sum
    finally:
        assert child.stdin is not None
        assert child.stdout is not None
        child.stdin.close()
        child.wait(10)
        child.stdout.close()


def test_cpu_clock_falls_back_to_psutil(monkeypatch: pytest.MonkeyPatch) -> None:
    import server.bench.fanout.cpu as fanout_cpu

    monkeypatch.setattr(fanout_cpu, "_process_clock_works", lambda: False)
    clock = CpuClock(os.getpid())
    assert clock.describe() == {"source": "psutil", "resolution_s": 0.01}
    t = psutil.Process().cpu_times()
    assert clock.seconds() >= t.user + t.system
