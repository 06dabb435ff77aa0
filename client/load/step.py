"""One load step: N viewers over P worker processes for S seconds, from start to summary.

The parent starts the step's synthetic sources (sessions other than the built-in demo), spawns
the workers (:mod:`client.load.worker`), and then moves the step through its :class:`Phase`
s, polling the workers' reports every 0.25 s:

``CONNECTING``
    the workers connect their viewers; it ends when every viewer is in, failed or ended, at the
    connect deadline (15 s plus 10 ms per viewer), or on a worker's error. A step in which no
    viewer connects goes straight to ``COLLECTING``: there is nothing to measure.
``WARMUP``
    frames flow but are not counted (``--warmup`` seconds, 1 by default).
``MEASURING``
    the window is open on every worker at once, for ``--seconds``.
``COLLECTING``
    the workers were told to stop; the step waits (30 s at most) for their results.

Every second it samples the server's and its own CPU and prints a progress line; a worker above
:data:`WORKER_CPU_WARN` % of a core while measuring is flagged, because then the *client*
limits the figures.
"""

from __future__ import annotations

import asyncio
import multiprocessing as mp
import os
import queue as queue_module
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Final

import numpy as np

from client.errors import ClientError, ServerRefused
from client.load.config import LoadtestConfig
from client.load.held import TARGET_FPS
from client.load.records import WorkerFailure, WorkerProgress, WorkerResult
from client.load.summary import probe_summary, step_summary
from client.load.target import ServerHandle, ServerProbe
from client.load.worker import WorkerConfig, refusal_text, run_worker
from client.pacing import Pacer
from client.source import SourceClient, synthetic_frame

WORKER_CPU_WARN: Final = 80.0
"""A worker above this % of one core while measuring may be what limits the figures."""

CONNECT_TIMEOUT_PER_VIEWER: Final = 0.01
"""Seconds added to the 15 s connect deadline per viewer of the step."""

POLL_SECONDS: Final = 0.25
COLLECT_SECONDS: Final = 30.0
"""Seconds the parent waits for the workers' results after telling them to stop."""


class Phase(Enum):
    """Where a step is (see the module doc)."""

    CONNECTING = "connecting"
    WARMUP = "warmup"
    MEASURING = "measuring"
    COLLECTING = "collecting"


@dataclass(slots=True)
class Timeline:
    """The step's clock, ``time.monotonic()`` seconds.

    Attributes:
        phase_ends: when the current phase is over at the latest (the connect deadline, the
            end of the warm-up or of the window, the wait for the results).
        next_sample: when the next CPU sample and progress line are due.
    """

    phase_ends: float
    next_sample: float


@dataclass(slots=True)
class Reports:
    """What the workers reported so far, and what the parent noticed."""

    latest: dict[int, WorkerProgress] = field(default_factory=dict)
    results: dict[int, WorkerResult] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    own_cpu: list[float] = field(default_factory=list)
    machine_cpu: list[float] = field(default_factory=list)

    def take(self, msg: object) -> None:
        """Record one message from a worker's queue."""
        if isinstance(msg, WorkerProgress):
            self.latest[msg.worker] = msg
        elif isinstance(msg, WorkerResult):
            self.results[msg.worker] = msg
        elif isinstance(msg, WorkerFailure):
            self.errors.append(f"worker {msg.worker}: {msg.error}")
            self.results[msg.worker] = WorkerResult.empty(msg.worker)

    def counts(self) -> tuple[int, int, int]:
        """(connected, failed, ended) viewers by the latest progress reports."""
        latest = self.latest.values()
        return (
            sum(p.connected for p in latest),
            sum(p.failed for p in latest),
            sum(p.ended for p in latest),
        )


async def _drive_source(
    url: str, session: str, token: str | None, stop: asyncio.Event, ready: asyncio.Event
) -> None:
    """A synthetic 30 fps source for ``session`` until ``stop`` (the step's own source)."""
    async with SourceClient(url, session, token, fps=TARGET_FPS) as source:
        ready.set()
        pacer = Pacer(TARGET_FPS)
        number = 0
        while not stop.is_set():
            await pacer.tick()
            await source.send(synthetic_frame(number, TARGET_FPS))
            number += 1


async def _start_sources(
    cfg: LoadtestConfig, url: str, stop: asyncio.Event
) -> list[asyncio.Task[None]]:
    """The step's synthetic sources, each streaming before the next starts.

    Sources first: they must be streaming before the viewers' warm-up starts, and connecting
    them before the workers spawn keeps their handshake clear of the spawn CPU spike.
    """
    tasks: list[asyncio.Task[None]] = []
    for session in cfg.sessions() if cfg.source_count else ():
        ready = asyncio.Event()
        task = asyncio.create_task(_drive_source(url, session, cfg.token, stop, ready))
        tasks.append(task)
        waiter = asyncio.create_task(ready.wait())
        await asyncio.wait({task, waiter}, timeout=30.0, return_when=asyncio.FIRST_COMPLETED)
        waiter.cancel()
        if task.done():
            stop.set()
            await asyncio.gather(*tasks, return_exceptions=True)
            exc = task.exception()
            reason = (
                refusal_text(exc, "--source-token", given=cfg.token is not None)
                if isinstance(exc, ServerRefused)
                else str(exc)
            )
            raise ClientError(f"the load-test source for {session!r} failed: {reason}")
    return tasks


def _split(total: int, parts: int) -> list[int]:
    base, extra = divmod(total, parts)
    return [base + (1 if i < extra else 0) for i in range(parts) if base + (i < extra) > 0]


class StepRun:
    """One step's workers, phases and samples (:func:`run_step` runs it)."""

    def __init__(
        self,
        cfg: LoadtestConfig,
        viewers: int,
        urls: Sequence[str],
        probes: Sequence[ServerProbe],
        progress: Callable[[str], None],
    ) -> None:
        import psutil

        self.cfg = cfg
        self.viewers = viewers
        self.urls = tuple(urls)
        self.probes = list(probes)
        self.progress = progress
        self.reports = Reports()
        self.phase = Phase.CONNECTING
        ctx = mp.get_context("spawn")
        self._ctx = ctx
        self.out = ctx.Queue()
        self.measure = ctx.Event()
        self.stop = ctx.Event()
        self.workers: list[Any] = []
        self.me = psutil.Process()
        started = time.monotonic()
        self.timeline = Timeline(
            phase_ends=started + 15.0 + viewers * CONNECT_TIMEOUT_PER_VIEWER,
            next_sample=started + 1.0,
        )

    def spawn(self) -> None:
        """Start the worker processes, each with its share of the viewers."""
        import psutil

        urls = self.urls
        for i, share in enumerate(_split(self.viewers, min(self.cfg.processes, self.viewers))):
            wcfg = WorkerConfig(
                worker=i,
                url=urls[0],
                urls=urls if len(urls) > 1 else (),
                sessions=self.cfg.sessions(),
                viewers=share,
                codec=self.cfg.codec,
                compact=self.cfg.compact,
                token=self.cfg.viewer_token,
                max_seconds=self.cfg.seconds + 120.0,
            )
            proc = self._ctx.Process(
                target=run_worker,
                args=(wcfg, self.out, self.measure, self.stop),
                name=f"loadtest-{i}",
                daemon=True,
            )
            proc.start()
            self.workers.append(proc)
        self.me.cpu_percent(None)
        psutil.cpu_percent(None)

    def drain(self) -> None:
        while True:
            try:
                msg = self.out.get_nowait()
            except queue_module.Empty:
                return
            self.reports.take(msg)

    def _enter(self, phase: Phase, ends: float) -> None:
        self.phase = phase
        self.timeline.phase_ends = ends

    def advance(self, now: float) -> bool:
        """Move to the next phase when this one is over; True once the step is done."""
        connected, failed, ended = self.reports.counts()
        over = now >= self.timeline.phase_ends
        if self.phase is Phase.CONNECTING:
            if failed >= self.viewers:  # nobody connected: collect the reasons now
                self.stop.set()
                self._enter(Phase.COLLECTING, now + COLLECT_SECONDS)
            elif (
                connected + failed + ended >= self.viewers
                or now > self.timeline.phase_ends
                or self.reports.errors
            ):
                self._enter(Phase.WARMUP, now + self.cfg.warmup)
        elif self.phase is Phase.WARMUP and over:
            self.measure.set()
            for node_probe in self.probes:
                node_probe.reset()
            self.me.cpu_percent(None)
            self._enter(Phase.MEASURING, now + self.cfg.seconds)
        elif self.phase is Phase.MEASURING and over:
            self.stop.set()
            self._enter(Phase.COLLECTING, now + COLLECT_SECONDS)
        return self.phase is Phase.COLLECTING and (
            len(self.reports.results) >= len(self.workers) or now > self.timeline.phase_ends
        )

    async def sample(self) -> None:
        """Sample the CPUs and print the progress line (once a second)."""
        import psutil

        cpu_server, rss = await asyncio.to_thread(self.probes[0].sample)
        for node_probe in self.probes[1:]:
            await asyncio.to_thread(node_probe.sample)
        mine = float(self.me.cpu_percent(None))
        machine = float(psutil.cpu_percent(None))
        measuring = self.phase is Phase.MEASURING
        if measuring:
            self.reports.own_cpu.append(mine)
            self.reports.machine_cpu.append(machine)
        latest = self.reports.latest.values()
        connected, failed, ended = self.reports.counts()
        fps_total = sum(p.fps_total for p in latest)
        worker_cpu = "/".join(f"{p.cpu:.0f}" for p in latest) or "-"
        # A progress sink with a ``status`` method (the CLI's) redraws this line in place
        # on a terminal and thins it out in a log; any other gets every line.
        status = getattr(self.progress, "status", None)
        show = self.progress if status is None else lambda text: status(text, self.phase.value)
        show(
            f"[{self.viewers:>5} viewers] {self.phase.value:<10} connected "
            f"{connected}/{self.viewers}{f' failed {failed}' if failed else ''}"
            f"{f' ended {ended}' if ended else ''}  "
            f"fps/viewer {fps_total / max(connected, 1):5.1f}  "
            f"cpu: self {mine:3.0f}% workers {worker_cpu}%  server "
            f"{'-' if cpu_server is None else f'{cpu_server:.0f}%'}"
            f"{'' if rss is None else f' {rss:.0f} MiB'}  machine {machine:.0f}%"
        )
        for p in latest:
            if measuring and p.cpu > WORKER_CPU_WARN:
                text = (
                    f"worker {p.worker} at {p.cpu:.0f}% CPU: the load generator "
                    "may be the bottleneck (use more --processes)"
                )
                if text not in self.reports.warnings[-len(self.workers) :]:
                    self.reports.warnings.append(text)
                    self.progress("warning: " + text)

    async def watch(self, sources: Sequence[asyncio.Task[None]]) -> None:
        """Poll the workers through the phases until the step is done."""
        while True:
            await asyncio.sleep(POLL_SECONDS)
            self.drain()
            now = time.monotonic()
            if not any(proc.is_alive() for proc in self.workers):
                self.drain()
                if len(self.reports.results) < len(self.workers):
                    self.reports.errors.append("every worker process exited before reporting")
                return
            for task in sources:
                if task.done() and not task.cancelled() and task.exception() is not None:
                    raise ClientError(f"the load-test source failed: {task.exception()}")
            if self.advance(now):
                return
            if now >= self.timeline.next_sample:
                self.timeline.next_sample += 1.0
                await self.sample()

    async def shut_down(self) -> None:
        """Stop every worker (terminating the stragglers) and read what is left."""
        self.stop.set()
        for proc in self.workers:
            await asyncio.to_thread(proc.join, 10.0)
            if proc.is_alive():
                proc.terminate()
                await asyncio.to_thread(proc.join, 5.0)
        self.drain()
        self.out.close()

    def summary(self) -> dict[str, Any]:
        """The step's entry of the report (:func:`client.load.summary.step_summary`)."""
        import psutil

        reports = self.reports
        results = reports.results
        for r in results.values():
            if r.cpu_max > WORKER_CPU_WARN:
                reports.warnings.append(f"worker {r.worker} peaked at {r.cpu_max:.0f}% CPU")
        ours = sum(float(np.mean(n.cpu)) for n in self.probes if n.cpu) + sum(
            r.cpu_mean for r in results.values()
        )
        cores = psutil.cpu_count() or 1
        busy = float(np.mean(reports.machine_cpu)) if reports.machine_cpu else None
        if busy is not None and busy > 85.0 and ours < 0.6 * busy * cores:
            reports.warnings.append(
                f"the machine was {busy:.0f}% busy but the server and the generator used only "
                f"{ours / cores:.0f}%: other processes competed for the CPU, figures are "
                "pessimistic"
            )
        missing = [i for i in range(len(self.workers)) if i not in results]
        reports.errors += [f"worker {i} reported no result" for i in missing]
        extra = {
            "generator_cpu": {
                "parent_mean": float(np.mean(reports.own_cpu)) if reports.own_cpu else None,
                "workers_mean": [results[i].cpu_mean for i in sorted(results)],
                "note": "percent of one core",
            },
            "server": probe_summary(self.probes[0]),
            "servers": [
                {"url": u, **probe_summary(n)} for u, n in zip(self.urls, self.probes, strict=True)
            ],
            "machine": {
                "cpu_percent_mean": busy,
                "cpu_percent_note": "all cores, 100 = every core busy",
                "loadavg_1min": os.getloadavg()[0],
            },
            "warnings": reports.warnings,
            "errors": reports.errors,
        }
        return step_summary(self.viewers, [results[i] for i in sorted(results)], self.cfg, extra)


async def run_step(
    cfg: LoadtestConfig,
    server: ServerHandle,
    viewers: int,
    probe: ServerProbe,
    progress: Callable[[str], None],
    others: Sequence[tuple[ServerHandle, ServerProbe]] = (),
) -> dict[str, Any]:
    """Run one step of ``viewers`` viewers; returns its summary (see
    :func:`client.load.summary.step_summary`).

    ``others``: more nodes whose viewers are measured in the same window (sources stay on
    ``server``).
    """
    source_stop = asyncio.Event()
    sources = await _start_sources(cfg, server.url, source_stop)
    urls = (server.url, *(s.url for s, _ in others))
    run = StepRun(cfg, viewers, urls, [probe, *(p for _, p in others)], progress)
    try:
        run.spawn()
        await run.watch(sources)
    finally:
        run.stop.set()
        source_stop.set()
        for task in sources:
            task.cancel()
        await asyncio.gather(*sources, return_exceptions=True)
        await run.shut_down()
    return run.summary()
