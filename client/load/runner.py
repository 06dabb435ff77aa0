"""Load generator: many viewers over several processes, fps and latency against viewer count.

One *step* runs N viewers for S seconds: the viewers are split over P worker processes
(:mod:`client.load.worker`, ``spawn``), each on its own asyncio loop, because one client
process saturates long before the server does (performance notes: at 500 viewers a single client
process was the bottleneck). The parent connects the workers' viewers, waits for a warm-up
second, opens the measuring window on every worker at once, and closes it after S seconds.

Per step it reports: per-viewer delivered fps (median, p5, min), which is the frames received
in the measuring window divided by the window (a viewer the server dropped or stopped feeding
half-way counts at its real, lower rate); how many viewers were still connected *and receiving*
at the window's end (``connected``) and how many ended early (``ended_early``: the
``dropped_connections`` closed before the end plus the ``stalled``, still open but without a
frame for a second); source → viewer latency p50/p95/p99 (from the source's timestamp; for the
built-in demo, whose frames carry animation time, from the server's deform time instead:
``latency_basis`` says which), frame gaps (drops the viewers saw), bytes per frame, the
generator's own CPU (parent and each worker; a worker above 80 % is flagged because then the
*client* limits the figures), and the server's CPU and memory (psutil on the pid when
self-hosted, else ``/metrics``).

``--ramp 100,500,1000`` (strictly ascending) runs one step per count. A step is *held at 30 fps*
when the median delivered fps >= 29.5, p99 latency <= ``--max-p99-ms`` (default 100 ms) and at
least 99 % of the viewers are still connected and receiving at the window's end (the rule of
:mod:`client.load.held`, which ``facecast bench fanout`` shares). The ramp stops
after two consecutive steps that are not held (one miss may be noise on a shared machine). The
report's ``max_viewers_held`` is the largest N such that *every* step up to N was held (the held
prefix of the ramp: a server that failed at 500 is not reported as holding 1000 because the
1000 step then passed); ``max_viewers_held_any`` is the largest step held at all, which is
larger only when a step after a miss passed.
A first step in which no viewer connects (:class:`ConnectError`) or no frame arrives
(:class:`ClientError`) ends the test: its figures would all be zeros, which read like a server
too slow rather than the setup error they are.

Tokens: ``token`` is the synthetic sources' source token, ``viewer_token`` the one every load
viewer sends (a server started with ``--viewer-token``). The JSON report never holds either: it
writes ``"***"`` for a token that was given.

Sessions other than the built-in demo (which the server animates itself at 30 fps) get
``--sources`` synthetic sources paced at 30 fps by this process; with M > 1 sources the sessions
are ``S``, ``S.2`` … ``S.M`` and viewers are spread over them round-robin.

``--compact`` makes every viewer a compact one (PROTOCOL.md §7): the server sends the operator
once and relays FAP frames instead of deforming and encoding. The load viewers only count the
frames (a real compact viewer deforms on its own CPU, which is not what is measured here).
Relayed FAP frames carry the source's stamp and no server stamp, so their latency is always
source → viewer.

Several nodes (``url`` plus ``extra_urls``, e.g. two ``facecast serve --redis`` nodes): the
viewers are spread over the nodes round-robin and measured at the same time; the synthetic
sources connect to the first node only, so every other node's viewers get frames that crossed
the shared backend. Server CPU/RSS are reported per node (``servers``; ``server`` is the first).

Safety: only loopback URLs are accepted; viewers <= 5,000 in total and <= 2,500 per process,
seconds <= 600, and every wait has a deadline.

The pieces: :mod:`client.load.config` (what to run), :mod:`client.load.target` (the server
under test and its CPU), :mod:`client.load.step` (one step's phases), :mod:`client.load.worker`
(a worker process), :mod:`client.load.summary` (a step in figures) and :mod:`client.load.report`
(the JSON and the plot).
"""

from __future__ import annotations

import asyncio
import os
import sys
import time
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

from client.load.config import LoadtestConfig
from client.load.held import HELD_FPS, HELD_FRACTION, TARGET_FPS, held_prefix
from client.load.report import redacted
from client.load.step import run_step
from client.load.summary import check_step, step_line
from client.load.target import ServerHandle, ServerProbe, start_server


async def run_loadtest(cfg: LoadtestConfig, progress: Callable[[str], None]) -> dict[str, Any]:
    """All steps of ``cfg``; returns the JSON-ready report."""
    server: ServerHandle
    if cfg.url is None:
        progress("starting facecast serve --host 127.0.0.1 --port 0 ...")
        server = await asyncio.to_thread(start_server, cfg.serve_args)
        progress(f"server at {server.url} (pid {server.pid})")
    else:
        server = ServerHandle(cfg.url)
    started = time.time()
    steps: list[dict[str, Any]] = []
    misses = 0
    try:
        probe = await asyncio.to_thread(ServerProbe, server)
        others = []
        for url in cfg.extra_urls:
            handle = ServerHandle(url)
            others.append((handle, await asyncio.to_thread(ServerProbe, handle)))
        for viewers in cfg.steps:
            step = await run_step(cfg, server, viewers, probe, progress, others)
            if not steps:
                # A first step that measured nothing is a setup error (wrong port, no source);
                # a later one is a result (the server gave out) and stays in the report.
                check_step(step, cfg, server.url)
            steps.append(step)
            progress(step_line(step))
            for text in step["warnings"]:
                if text.startswith("the machine was"):
                    progress("warning: " + text)
            misses = 0 if step["held"] else misses + 1
            if misses >= 2:
                break
    finally:
        if cfg.url is None:
            await asyncio.to_thread(server.stop)
    return {
        "kind": "facecast-loadtest/1",
        "started": started,
        "config": {
            **asdict(cfg),
            # Reports get pasted and committed: never a credential, only whether one was given.
            "token": redacted(cfg.token),
            "viewer_token": redacted(cfg.viewer_token),
            "url": server.url,
            "urls": [server.url, *cfg.extra_urls],
            "self_hosted": cfg.url is None,
        },
        "criterion": {
            "fps_median_min": HELD_FPS,
            "latency_p99_max_ms": cfg.max_p99_ms,
            "connected_min_fraction": HELD_FRACTION,
            "connected_means": "still connected and receiving at the end of the window",
            "target_fps": TARGET_FPS,
        },
        "machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0]},
        "steps": steps,
        "max_viewers_held": held_prefix(steps),
        "max_viewers_held_any": max((s["viewers"] for s in steps if s["held"]), default=None),
    }
