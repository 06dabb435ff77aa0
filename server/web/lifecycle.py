"""The app's life: building its state (faces, folders, hub, auth, upload children, the demo
source), the tasks that run beside it, and stopping it step by step."""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import math
import shutil
import tempfile
import time
from collections.abc import Awaitable, Callable, Coroutine, Mapping
from pathlib import Path
from typing import Any

from server.config import FaceSpec, ServerConfig
from server.core.cache import sweep_stale_temporaries
from server.errors import ConfigError
from server.hub.backend import HubBackend, MemoryBackend, default_node_id
from server.hub.hub import Hub
from server.hub.metrics import Metrics
from server.hub.recording import Recorder
from server.loading.face_jobs import warm_face_job
from server.loading.processes import WeightsProcesses
from server.loading.registry import FaceEntry, FaceRegistry, Loader, ServedFace, call_with_progress
from server.loading.startup_check import warn_fdp_errors
from server.web.auth import Authenticator
from server.web.limits import HostLimits
from server.web.state import AppState
from server.web.ws_frames import binary_frame

log = logging.getLogger(__name__)

DEMO_SESSION = "demo"
DEMO_FACE = "demo"


LOOP_TICK = 0.1
"""Period of the lag probe. How late the timer fires measures a stall at any period; a 10 ms
probe cost 0.009 of a core on an idle server (measured), a 100 ms one a tenth of that."""


STALL_WARN_SECONDS = 0.1
"""A loop lag past this is a stall every viewer sees (three frames at 30 fps): logged."""
STALL_WARN_EVERY = 1.0
"""Seconds between two stall warnings at most (a stalling server must not flood its log)."""


async def watch_loop(st: AppState) -> None:
    """Measure event-loop lag: how late a periodic timer fires (CPU work on the loop shows here).

    Every stall past :data:`STALL_WARN_SECONDS` is logged, at most one line a second with the
    count since the last one (only a new maximum used to be, so repeated stalls went unseen).
    """
    observe = st.metrics.loop_lag_seconds.observe
    unreported = 0
    last_warning = -math.inf
    while True:
        before = time.monotonic()
        await asyncio.sleep(LOOP_TICK)
        now = time.monotonic()
        lag = max(0.0, now - before - LOOP_TICK)
        observe(lag)
        st.loop_lag_max = max(st.loop_lag_max, lag)
        if lag > STALL_WARN_SECONDS:
            unreported += 1
            if now - last_warning >= STALL_WARN_EVERY:
                log.warning(
                    "event loop stalled seconds=%.3f stalls=%d max=%.3f",
                    lag,
                    unreported,
                    st.loop_lag_max,
                )
                unreported, last_warning = 0, now


FaceFactory = Callable[[ServerConfig, FaceRegistry], None]
"""Loads the start-up faces into the registry (blocking; runs in a worker thread)."""


Progress = Callable[[str, int, int], None]


def _with_log(entry: FaceEntry, loader: Loader) -> Loader:
    """``loader`` whose progress also goes to the log (stderr), at most once a second."""
    last = [0.0]

    def progress(stage: str, done: int, total: int) -> None:
        entry.progress(stage, done, total)
        now = time.monotonic()
        if now - last[0] >= 1.0 or done >= total:
            last[0] = now
            log.info("weights face=%s stage=%s done=%d total=%d", entry.id, stage, done, total)

    return lambda _progress: loader(progress)


def load_startup_faces(config: ServerConfig, registry: FaceRegistry) -> None:
    """The demo face (unless disabled) and every configured ``--mesh/--fdp`` pair."""
    from server.core.face import Face

    if config.demo:
        entry = registry.reserve(DEMO_FACE, "demo")
        registry.load_now(
            entry,
            lambda progress: call_with_progress(
                Face.demo, progress, mode=config.weights_mode, semantics=config.semantics
            ),
        )
    for spec in config.faces:
        entry = registry.reserve(spec.face_id(), "config")
        log.info("loading face id=%s mesh=%s fdp=%s", entry.id, spec.mesh, spec.fdp)

        def load(progress: Progress, spec: FaceSpec = spec) -> ServedFace:
            face: Face = call_with_progress(
                Face.load,
                progress,
                spec.mesh,
                spec.fdp,
                mode=config.weights_mode,
                cache_dir=config.cache_dir,
                semantics=config.semantics,
            )
            # said before the face is ready, so it is above the URL the user will open
            warn_fdp_errors(spec.face_id(), face.mesh, spec.mesh, spec.fdp)
            return face

        registry.load_now(entry, _with_log(entry, load))


def make_backend(config: ServerConfig, metrics: Metrics) -> HubBackend:
    """In-memory (one node) unless ``redis`` is configured."""
    node_id = config.node_id or default_node_id()
    if config.redis is None:
        return MemoryBackend(node_id)
    from server.hub.redis_backend import RedisBackend, redacted

    log.info("node id=%s sharing sessions through redis=%s", node_id, redacted(config.redis))
    return RedisBackend(config.redis, node_id, metrics=metrics, heartbeat=config.redis_heartbeat)


GC_THRESHOLDS = (10_000, 50, 1_000)
"""Young-generation collections every 10k allocations instead of 700, old ones far rarer."""


def _settle_garbage_collector() -> None:
    """Keep CPython's cyclic collector off the fan-out path.

    Measured by ``facecast bench fanout``: with the default thresholds a full collection walks
    every object the imports and the faces created and pauses the event loop 120-756 ms every
    few seconds under 1,000 viewers (every viewer then sees a frame gap). Freezing what exists
    after start-up removes it from every later collection, and the higher thresholds leave
    only collections of the per-connection objects, short and rare (no pause seen at 1,000
    viewers). Memory is watched by the soak test.
    """
    gc.collect()
    gc.freeze()
    gc.set_threshold(*GC_THRESHOLDS)


async def build_state(
    config: ServerConfig, face_factory: FaceFactory, faces: Mapping[str, ServedFace] | None
) -> AppState:
    metrics = Metrics(config.metrics_cache)
    registry = FaceRegistry()
    if faces is not None:
        for face_id, face in faces.items():
            entry = registry.reserve(face_id, "given")
            registry.load_now(entry, lambda _progress, face=face: face)  # type: ignore[misc]
    else:
        await asyncio.to_thread(face_factory, config, registry)
    # Folders before the hub: a failure here leaves no hub or backend running.
    recorder = Recorder(config.record_dir, metrics) if config.record_dir is not None else None
    upload_dir = await _upload_folder(config)
    hub = Hub(
        registry,
        metrics,
        offload_vertices=config.offload_vertices,
        threads=config.deform_threads,
        max_sessions=config.max_sessions,
        backend=make_backend(config, metrics),
        prepare_frame=binary_frame,
    )
    await hub.start()
    _settle_garbage_collector()
    auth = Authenticator(config)
    limits = HostLimits(config.max_connections_per_host)
    st = AppState(
        config,
        metrics,
        auth,
        registry,
        hub,
        recorder,
        upload_dir,
        limits,
        _weights_processes(config),
        _own_upload_dir=True,
    )
    if auth.dev_mode:
        log.warning(
            "dev mode: listening on loopback with no token configured; loopback peers may "
            "publish and upload without a token (set tokens before exposing this server)"
        )
    st.tasks.append(_supervised(watch_loop(st), "loop-watch"))
    if config.demo and registry.ready_face(DEMO_FACE) is not None:
        from server.hub.demo_source import DemoAnimation, drive

        hub.pin(DEMO_SESSION)
        st.tasks.append(_supervised(drive(hub, DEMO_SESSION, DemoAnimation()), "demo-animation"))
    return st


async def _upload_folder(config: ServerConfig) -> Path:
    """This server's own folder for uploads, removed at shutdown.

    Under the cache's ``uploads`` (on the cache's disk, not a small /tmp) when there is a
    cache: servers sharing a cache folder never share an upload folder, and uploads are not
    kept across runs (not reloaded).
    """
    if config.cache_dir is None:
        return Path(tempfile.mkdtemp(prefix="facecast-uploads-"))
    parent = config.cache_dir / "uploads"
    try:
        parent.mkdir(parents=True, exist_ok=True)
        upload_dir = Path(tempfile.mkdtemp(prefix="server-", dir=parent))
    except OSError as exc:
        raise ConfigError(
            f"cache_dir {config.cache_dir}: cannot create a folder in {parent} "
            f"({exc.strerror}); point cache_dir at a writable directory"
        ) from None
    await asyncio.to_thread(sweep_stale_temporaries, config.cache_dir)
    return upload_dir


def _weights_processes(config: ServerConfig) -> WeightsProcesses | None:
    if not config.weights_processes:
        return None
    return WeightsProcesses(
        config.weights_processes,
        timeout=config.weights_timeout,
        standby=warm_face_job if config.weights_standby else None,
    )


def _supervised(coro: Coroutine[Any, Any, None], name: str) -> asyncio.Task[None]:
    """A task of the app's life: if it ever ends on its own, the log says so at once."""
    task = asyncio.create_task(coro, name=name)
    task.add_done_callback(_report_task_end)
    return task


def _report_task_end(task: asyncio.Task[None]) -> None:
    if task.cancelled():
        return
    exc = task.exception()
    if exc is not None:
        log.error("task %s died", task.get_name(), exc_info=exc)
    else:
        log.error("task %s ended early", task.get_name())


async def stop_state(st: AppState) -> None:
    """Each step runs even when one before it fails: recordings are closed whatever else
    went wrong (their headers get their frame counts only here)."""

    async def cancel_tasks() -> None:
        for task in st.tasks:
            task.cancel()
        for task in st.tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):  # logged when it died
                await task

    async def close_recorder() -> None:
        if st.recorder is not None:
            await asyncio.to_thread(st.recorder.close)

    async def close_upload_children() -> None:
        # First: a child computing a big face's weights would otherwise outlive the server.
        if st.weights_processes is not None:
            await asyncio.to_thread(st.weights_processes.close)

    steps: list[tuple[str, Callable[[], Awaitable[None]]]] = [
        ("stopping upload processes", close_upload_children),
        ("stopping the app's tasks", cancel_tasks),
        ("closing the sessions", st.hub.close),
        ("closing the recordings", close_recorder),
    ]
    for what, step in steps:
        try:
            await step()
        except Exception:
            log.exception("shutdown: %s failed; going on", what)
    if st._own_upload_dir:
        shutil.rmtree(st.upload_dir, ignore_errors=True)
