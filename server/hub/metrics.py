"""Prometheus metrics in a registry owned by one app instance (never the global default).

Labels are bounded: per session and per face or codec, never per viewer (per-viewer drops are in
``/api/sessions/{id}``).
"""

from __future__ import annotations

import asyncio

from prometheus_client import (
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    generate_latest,
)
from prometheus_client.exposition import CONTENT_TYPE_LATEST

# Work per frame is microseconds to a few milliseconds; latency up to a few hundred ms.
_WORK_BUCKETS = (1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.1)
_LATENCY_BUCKETS = (2.5e-4, 5e-4, 1e-3, 2.5e-3, 5e-3, 1e-2, 2.5e-2, 5e-2, 0.1, 0.25, 1.0)


class Metrics:
    """All facecast metrics, registered in ``self.registry``."""

    content_type = CONTENT_TYPE_LATEST

    def __init__(self, scrape_cache: float = 0.0) -> None:
        self.scrape_cache = scrape_cache
        """Seconds a rendered body is served again (the ``metrics_cache`` setting)."""
        self._scraped: tuple[float, bytes] | None = None
        self._scrape_lock = asyncio.Lock()
        self.registry = CollectorRegistry(auto_describe=True)
        # Registration order is the order of the exposition.
        self._register_session_metrics(self.registry)
        self._register_work_metrics(self.registry)
        self._register_backend_metrics(self.registry)

    def _register_session_metrics(self, r: CollectorRegistry) -> None:
        """Frames in and out, drops, rates and connections, per session."""
        self.frames_in = Counter(
            "facecast_frames_in", "FAP frames accepted from sources", ["session"], registry=r
        )
        self.frames_rate_dropped = Counter(
            "facecast_frames_rate_dropped",
            "source frames dropped for exceeding the declared frame rate",
            ["session"],
            registry=r,
        )
        self.frames_skipped = Counter(
            "facecast_frames_skipped",
            "accepted frames superseded before they were deformed (deformation slower than input)",
            ["session"],
            registry=r,
        )
        # Incremented in bulk, once per fan-out (server/hub/session.py Session._count_written), and
        # once per send only for frames a slow viewer's sender took from its mailbox.
        self.frames_out = Counter(
            "facecast_frames_out", "frame messages sent to viewers", ["session"], registry=r
        )
        self.viewer_drops = Counter(
            "facecast_viewer_drops",
            "frames replaced in a viewer's mailbox before it could be sent (slow viewer)",
            ["session"],
            registry=r,
        )
        self.fps_in = Gauge(
            "facecast_fps_in", "source frames per second (last seconds)", ["session"], registry=r
        )
        self.fps_out = Gauge(
            "facecast_fps_out",
            "frames per second to viewers (last seconds)",
            ["session"],
            registry=r,
        )
        self.viewers = Gauge("facecast_viewers", "connected viewers", ["session"], registry=r)
        self.sources = Gauge("facecast_sources", "connected sources", ["session"], registry=r)

    def _register_work_metrics(self, r: CollectorRegistry) -> None:
        """Time per frame (deform, encode, latency), closes, loop lag and recorded frames."""
        self.deform_seconds = Histogram(
            "facecast_deform_seconds",
            "time to deform one frame for one face",
            ["face"],
            buckets=_WORK_BUCKETS,
            registry=r,
        )
        self.encode_seconds = Histogram(
            "facecast_encode_seconds",
            "time to encode one frame of deltas with one codec",
            ["codec"],
            buckets=_WORK_BUCKETS,
            registry=r,
        )
        self.latency_seconds = Histogram(
            "facecast_latency_seconds",
            "server-side latency: source frame arrival to the write of its messages, observed "
            "once per frame at the end of its fan-out (the viewers written directly) and once "
            "per frame a slow viewer's sender wrote from its mailbox",
            ["session"],
            buckets=_LATENCY_BUCKETS,
            registry=r,
        )
        self.ws_closed = Counter(
            "facecast_ws_closed",
            "WebSocket connections closed by the server, by role and close code",
            ["role", "code"],
            registry=r,
        )
        self.loop_lag_seconds = Histogram(
            "facecast_loop_lag_seconds",
            "how late the event loop woke a 10 ms timer (a stall blocks every connection)",
            buckets=(1e-3, 2.5e-3, 5e-3, 1e-2, 2.5e-2, 5e-2, 0.1, 0.25, 1.0),
            registry=r,
        )
        self.recorded = Counter(
            "facecast_recorded_frames", "frames written to recordings", ["session"], registry=r
        )

    def _register_backend_metrics(self, r: CollectorRegistry) -> None:
        """The Redis backend of a scaled-out deployment."""
        self.redis_up = Gauge(
            "facecast_redis_up",
            "1 while the Redis backend is reachable, 0 while it is not (always 0 without --redis)",
            registry=r,
        )
        self.backend_frames = Counter(
            "facecast_backend_frames",
            "FAP frames exchanged with other nodes: published, received, or dropped because "
            "Redis was unreachable or too slow",
            ["direction"],
            registry=r,
        )

    def render(self) -> bytes:
        """The Prometheus text exposition of this registry (≈ 0.1 s with 256 sessions: call
        it off the event loop, see :meth:`scrape`)."""
        return generate_latest(self.registry)

    async def scrape(self, now: float) -> bytes:
        """The exposition for ``GET /metrics``: rendered in a worker thread, and at most once
        per :attr:`scrape_cache` seconds however many scrapers ask (``now``: monotonic s), so
        neither a big registry nor a flood of requests stalls the streams."""
        cached = self._scraped
        if cached is not None and now - cached[0] < self.scrape_cache:
            return cached[1]
        async with self._scrape_lock:  # concurrent scrapes share one render
            cached = self._scraped
            if cached is not None and now - cached[0] < self.scrape_cache:
                return cached[1]
            body = await asyncio.to_thread(self.render)
            self._scraped = (now, body)
            return body
