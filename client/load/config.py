"""What one load test runs: its viewer counts, sessions, nodes and limits, checked up front.

A load test must never leave the machine (:func:`check_loopback`) and never run unbounded:
viewers <= 5,000 in total and <= 2,500 per process, seconds <= 600, a strictly ascending ramp
(the held prefix of :func:`client.load.held.held_prefix` only means something when each step
asks more of the server than the one before).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Final

from client.endpoints import check_url
from client.errors import ClientError
from client.load.worker import MAX_VIEWERS_PER_WORKER

MAX_VIEWERS: Final = 5000
MAX_SECONDS: Final = 600.0
MAX_PROCESSES: Final = 32
DEMO_SESSION: Final = "demo"
"""The built-in session the server animates itself at 30 fps (it needs no load-test source)."""
LOOPBACK_HOSTS: Final = frozenset({"127.0.0.1", "localhost", "::1"})


@dataclass(frozen=True, slots=True)
class LoadtestConfig:
    """One load test (see the module docstring for the meaning of each figure)."""

    url: str | None
    session: str = DEMO_SESSION
    steps: tuple[int, ...] = (100,)
    sources: int | None = None
    seconds: float = 10.0
    codec: str = "q16z"
    compact: bool = False
    processes: int = 2
    max_p99_ms: float = 100.0
    token: str | None = None
    """Source token for the synthetic sources."""
    viewer_token: str | None = None
    """Viewer token every load viewer sends (a server with ``--viewer-token``)."""
    warmup: float = 1.0
    serve_args: tuple[str, ...] = ()
    extra_urls: tuple[str, ...] = ()
    """More nodes of the same cluster, load-tested at the same time as ``url``."""

    def __post_init__(self) -> None:
        if self.url is not None:
            check_loopback(self.url)
        for url in self.extra_urls:
            check_loopback(url)
        if self.extra_urls and self.url is None:
            raise ClientError("several nodes need a --url for each (no self-hosted server)")
        if not self.steps or any(not 1 <= n <= MAX_VIEWERS for n in self.steps):
            raise ClientError(f"viewer counts must be in 1..{MAX_VIEWERS}, got {self.steps}")
        # max_viewers_held is the held prefix of the ramp, which only means something when
        # each step asks more of the server than the one before.
        if any(later <= earlier for earlier, later in itertools.pairwise(self.steps)):
            raise ClientError(
                "--ramp must be strictly ascending viewer counts such as 100,500,1000; got "
                + ",".join(str(n) for n in self.steps)
            )
        if not 0.5 <= self.seconds <= MAX_SECONDS:
            raise ClientError(f"--seconds must be in 0.5..{MAX_SECONDS:g}, got {self.seconds}")
        if not 1 <= self.processes <= MAX_PROCESSES:
            raise ClientError(f"--processes must be in 1..{MAX_PROCESSES}, got {self.processes}")
        if max(self.steps) > self.processes * MAX_VIEWERS_PER_WORKER:
            raise ClientError(
                f"{max(self.steps)} viewers need at least "
                f"{math.ceil(max(self.steps) / MAX_VIEWERS_PER_WORKER)} processes "
                f"(at most {MAX_VIEWERS_PER_WORKER} per process)"
            )
        if self.sources is not None and not 0 <= self.sources <= 64:
            raise ClientError(f"--sources must be in 0..64, got {self.sources}")
        if not self.max_p99_ms > 0:
            raise ClientError(f"--max-p99-ms must be positive, got {self.max_p99_ms}")

    @property
    def urls(self) -> tuple[str, ...]:
        return (*((self.url,) if self.url is not None else ()), *self.extra_urls)

    @property
    def source_count(self) -> int:
        if self.sources is not None:
            return self.sources
        return 0 if self.session == DEMO_SESSION else 1

    def sessions(self) -> tuple[str, ...]:
        count = max(1, self.source_count)
        return (self.session, *(f"{self.session}.{k}" for k in range(2, count + 1)))


def check_loopback(url: str) -> None:
    """Refuse any URL whose host is not loopback: a load test must never leave the machine.

    Raises:
        ConnectError: not a ws(s)/http(s) URL with a host and a valid port.
        ClientError: the host is not 127.0.0.1, localhost or ::1.
    """
    host = check_url(url).hostname
    if host not in LOOPBACK_HOSTS:
        raise ClientError(
            f"refusing to load-test {url!r}: only 127.0.0.1 / localhost / ::1 are allowed"
        )
