"""What one running app owns: created by the lifespan (:mod:`server.web.lifecycle`), reached by
every route and endpoint as ``app.state.facecast``, closed at shutdown."""

from __future__ import annotations

import asyncio
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from fastapi import Request, WebSocket

from server.config import ServerConfig
from server.hub.hub import Hub
from server.hub.metrics import Metrics
from server.hub.recording import Recorder
from server.loading.processes import WeightsProcesses
from server.loading.registry import FaceRegistry
from server.web.auth import Authenticator
from server.web.limits import HostLimits


@dataclass(eq=False)
class AppState:
    """Everything one running app owns; created by the lifespan, closed at shutdown."""

    config: ServerConfig
    metrics: Metrics
    auth: Authenticator
    faces: FaceRegistry
    hub: Hub
    recorder: Recorder | None
    upload_dir: Path
    limits: HostLimits
    weights_processes: WeightsProcesses | None
    """Where uploaded faces are parsed and their weights computed (child processes); None
    (``weights_processes = 0``): in their loading threads, in this process."""
    inline_loads: threading.Lock = field(default_factory=threading.Lock)
    """With ``weights_processes = 0``: held by the one upload loading in this process (the
    others wait, stage ``queued``): loads in threads would otherwise run all at once, each
    holding a big face's memory and competing for the GIL."""
    started: float = field(default_factory=time.time)
    tasks: list[asyncio.Task[None]] = field(default_factory=list)
    loop_lag_max: float = 0.0
    """Worst event-loop lag seen (seconds), see :func:`watch_loop`."""
    _own_upload_dir: bool = False


def app_state(conn: Request | WebSocket) -> AppState:
    """The state of the app serving ``conn``."""
    state: AppState = conn.app.state.facecast
    return state
