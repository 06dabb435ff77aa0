"""Per-peer limits of the WebSocket endpoints."""

from __future__ import annotations


class HostLimits:
    """Open WebSocket connections per peer address, against ``max_connections_per_host``."""

    def __init__(self, per_host: int) -> None:
        self.per_host = per_host
        self._open: dict[str, int] = {}

    def acquire(self, host: str) -> bool:
        count = self._open.get(host, 0)
        if self.per_host and count >= self.per_host:
            return False
        self._open[host] = count + 1
        return True

    def release(self, host: str) -> None:
        count = self._open.get(host, 0) - 1
        if count > 0:
            self._open[host] = count
        else:
            self._open.pop(host, None)
