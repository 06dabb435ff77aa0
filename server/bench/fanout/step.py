"""One step of ``facecast bench fanout``: load workers connect, warm up, one window is measured.

The viewers and sources run in ``spawn`` processes (:mod:`server.bench.fanout.worker`); the
driver arms a shared window, reads the server's and the machine's CPU at its edges (and once a
second inside it), stops the workers and collects their results on a queue.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import multiprocessing as mp
import os
import queue as queue_module
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from server.bench.fanout.cpu import (
    CpuClock,
    Snapshot,
    machine_figures,
    server_figures,
    snapshot,
)
from server.bench.fanout.plan import ARM_LEAD, FPS, HOST, SAMPLE_LATE_WARN, Progress, Step
from server.bench.fanout.summary import summarise_step
from server.bench.fanout.worker import WorkerConfig, worker_main


def auto_processes(viewers: int) -> int:
    """Load-generator processes for ``viewers`` viewers: one per 500, 2 to 8."""
    return min(8, max(2, math.ceil(viewers / 500)))


def deal(items: Sequence[str], parts: int) -> list[tuple[str, ...]]:
    """``items`` dealt round-robin into ``parts`` shares."""
    return [tuple(items[i::parts]) for i in range(parts)]


@dataclass
class _Inbox:
    """What the workers reported on their queue, by kind."""

    queue: Any
    latest: dict[int, dict[str, Any]] = field(default_factory=dict)
    """worker -> its last progress report."""
    results: dict[int, dict[str, Any]] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)

    def drain(self) -> None:
        while True:
            try:
                msg = self.queue.get_nowait()
            except queue_module.Empty:
                return
            if msg["kind"] == "progress":
                self.latest[msg["worker"]] = msg
            elif msg["kind"] == "result":
                self.results[msg["worker"]] = msg
            else:
                self.errors.append(f"worker {msg['worker']}: {msg['error']}")


async def run_step(step: Step, progress: Progress) -> dict[str, Any]:
    """Connect, warm up, measure one window, collect: the step's summary (see
    :func:`server.bench.fanout.summary.summarise_step`) with its server and machine figures."""
    import psutil

    n = len(step.viewers)
    parts = step.processes or auto_processes(n)
    parts = max(1, min(parts, max(n, len(step.sources), 1)))
    ctx = mp.get_context("spawn")
    inbox = _Inbox(ctx.Queue())
    window = ctx.Array("d", [math.inf, math.inf], lock=False)
    stop = ctx.Event()
    connect_budget = 20.0 + n / 100.0
    max_seconds = connect_budget + step.warmup + ARM_LEAD + step.seconds + 30.0
    workers = _start_workers(step, parts, ctx, inbox.queue, window, stop, max_seconds)
    clock = CpuClock(step.pid)
    driver = psutil.Process()
    bench: list[Any] = []
    for pid in step.bench_pids:
        with contextlib.suppress(psutil.Error):
            bench.append(psutil.Process(pid))
    loop = asyncio.get_running_loop()
    try:
        await _wait_connected(step, parts, inbox, connect_budget, progress)
        await asyncio.sleep(step.warmup)
        s0, s1, server_cpu, span = await _measure_window(step, window, clock, driver, bench)
        stop.set()
        deadline = loop.time() + 30.0
        while len(inbox.results) + len(inbox.errors) < parts and loop.time() < deadline:
            await asyncio.sleep(0.1)
            inbox.drain()
    finally:
        await _stop_workers(workers, stop, inbox)
    return _step_figures(step, inbox, span, s0, s1, clock, server_cpu)


def _start_workers(
    step: Step, parts: int, ctx: Any, out: Any, window: Any, stop: Any, max_seconds: float
) -> list[Any]:
    """``parts`` started worker processes, the step's viewers and sources dealt among them."""
    workers = []
    viewer_shares = deal(step.viewers, parts)
    source_shares = deal(step.sources, parts)
    for i in range(parts):
        cfg = WorkerConfig(
            worker=i,
            host=HOST,
            port=step.port,
            viewers=viewer_shares[i],
            sources=source_shares[i],
            frames=step.frames,
            mesh=step.mesh,
            codec=step.codec,
            compact=step.compact,
            fps=FPS,
            phase=i / parts,
            max_seconds=max_seconds,
        )
        proc = ctx.Process(
            target=worker_main, args=(cfg, out, window, stop), name=f"fanout-{i}", daemon=True
        )
        proc.start()
        workers.append(proc)
    return workers


async def _wait_connected(
    step: Step, parts: int, inbox: _Inbox, budget: float, progress: Progress
) -> None:
    """Until every viewer streams and every source is welcomed, or ``budget`` seconds pass
    (an error in ``inbox`` then says how many were streaming)."""
    loop = asyncio.get_running_loop()
    n = len(step.viewers)
    started = loop.time()
    last_note = started
    while True:
        await asyncio.sleep(0.2)
        inbox.drain()
        streaming = sum(p["streaming"] for p in inbox.latest.values())
        src = sum(p["sources"] for p in inbox.latest.values())
        if streaming >= n and src >= len(step.sources) and len(inbox.latest) == parts:
            return
        if inbox.errors or loop.time() - started > budget:
            inbox.errors.append(f"only {streaming}/{n} viewers streaming after connecting")
            return
        if loop.time() - last_note > 2.0:
            last_note = loop.time()
            progress(f"  [{step.label}] connecting: {streaming}/{n} viewers streaming")


async def _measure_window(
    step: Step, window: Any, clock: CpuClock, driver: Any, bench: Sequence[Any]
) -> tuple[Snapshot, Snapshot, list[float], tuple[float, float]]:
    """Arm the shared ``window`` [t0, t1) (Unix s), read the CPU at its edges and the server's
    CPU % once a second inside it: (readings at t0 and t1, CPU % per second, (t0, t1))."""
    # Viewers read the window per message, so arming ahead is for the workers' CPU timing
    # and their armed_at report, which tells a stalled load worker.
    t0 = time.time() + ARM_LEAD
    t1 = t0 + step.seconds
    window[0], window[1] = t0, t1
    await asyncio.sleep(max(0.0, t0 - time.time()))
    server_cpu: list[float] = []
    s0 = snapshot(clock, driver, bench)
    next_sample, last_cpu, last_t = s0.wall + 1.0, s0.server, s0.wall
    while time.time() < t1:
        await asyncio.sleep(max(0.0, min(next_sample, t1) - time.time()))
        now = time.time()
        if now >= next_sample:
            total = clock.seconds()
            server_cpu.append(100.0 * (total - last_cpu) / (now - last_t))
            last_cpu, last_t, next_sample = total, now, next_sample + 1.0
    return s0, snapshot(clock, driver, bench), server_cpu, (t0, t1)


async def _stop_workers(workers: Sequence[Any], stop: Any, inbox: _Inbox) -> None:
    """Stop every worker (terminated after 10 s) and read what is left on the queue."""
    stop.set()
    killed = []
    for i, proc in enumerate(workers):
        await asyncio.to_thread(proc.join, 10.0)
        if proc.is_alive():
            proc.terminate()
            await asyncio.to_thread(proc.join, 5.0)
            killed.append(i)
    if killed:
        # A worker killed mid-write leaves half a message in the queue's pipe, and reading
        # it would wait forever (this process holds the write end too): what the others
        # sent was drained above; the killed ones are errors.
        inbox.errors.extend(f"worker {i}: did not stop within 10 s; terminated" for i in killed)
        inbox.queue.cancel_join_thread()
    else:
        inbox.drain()
    inbox.queue.close()


def _step_figures(
    step: Step,
    inbox: _Inbox,
    window: tuple[float, float],
    s0: Snapshot,
    s1: Snapshot,
    clock: CpuClock,
    server_cpu: list[float],
) -> dict[str, Any]:
    """The workers' summary with the server's and the machine's figures and their warnings."""
    import psutil

    t0, t1 = window
    results = [inbox.results[i] for i in sorted(inbox.results)]
    summary = summarise_step(step, results, inbox.errors, window)
    clients = sum(c["cpu_pct"] for c in summary["clients"]) / 100.0
    machine = machine_figures(s0, s1, clients)
    summary["machine"] = machine
    others = machine["other_processes_cores"]
    if others > 0.25:
        summary["warnings"].append(
            f"other processes used {others:.2f} cores of {os.cpu_count()} during the window: "
            "latency and fps of this step are pessimistic"
        )
    if machine["steal_cores"] > 0.1:
        summary["warnings"].append(
            f"the hypervisor stole {machine['steal_cores']:.2f} cores during the window"
        )
    summary["server"] = server_figures(s0, s1, summary["frames"], window, clock)
    summary["server"]["cpu_pct_per_s_max"] = round(max(server_cpu, default=0.0), 1)
    with contextlib.suppress(psutil.Error):
        summary["server"]["threads"] = psutil.Process(step.pid).num_threads()
    late = max(s0.wall - t0, s1.wall - t1)
    if late > SAMPLE_LATE_WARN:
        summary["warnings"].append(
            f"the driver read the server's CPU {1e3 * late:.0f} ms after a window edge: "
            "its CPU per frame assumes a steady rate over that time"
        )
    return summary
