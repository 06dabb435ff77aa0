"""Which ``Host`` a request may name, and which web pages may drive the server.

Browsers let any page open a WebSocket to any address and POST a form to it; only the page's
``Origin`` header tells them apart, and only the ``Host`` header tells a DNS-rebinding page
(its own name resolved to 127.0.0.1) from the server's own page. In dev mode (loopback, no
tokens) every loopback peer may publish, so without these checks any web page could publish
into ``demo`` or upload a face. :class:`OriginGuard` (pure ASGI, so it sees WebSocket upgrades
too) applies:

* **Host**: the host part must be one of the allowed hosts (``allowed_hosts``; default: the
  bound address, plus ``localhost``, ``127.0.0.1`` and ``::1`` when it is a loopback one; any
  when bound to all addresses, where the names are not known). Others: 421.
* **Origin**, on WebSocket upgrades and on state-changing requests (POST, PUT, PATCH, DELETE):
  absent (not a browser), the request's own origin (``scheme://Host``), one of
  ``allowed_origins``, or, in dev mode, a page served from a loopback host. Others: 403.

A refused WebSocket upgrade gets the same HTTP status (421 or 403) and reason as a request,
through the ASGI denial-response extension.
"""

from __future__ import annotations

import logging
from urllib.parse import urlsplit

from starlette.types import ASGIApp, Receive, Scope, Send

from server.config import ServerConfig, is_loopback

log = logging.getLogger(__name__)

LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1"})
UNSAFE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
WILDCARDS = frozenset({"0.0.0.0", "::", ""})


def _names(text: str | None) -> set[str]:
    return {n.strip().lower() for n in (text or "").split(",") if n.strip()}


def host_of(header: str) -> str:
    """The host part of a ``Host`` header or of an origin's netloc, lower case, no brackets."""
    host = header.strip().lower()
    if host.startswith("["):
        return host[1 : host.find("]")] if "]" in host else host
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


class OriginPolicy:
    """The allowed hosts and origins of one server (see the module doc)."""

    def __init__(self, config: ServerConfig, dev_mode: bool) -> None:
        bound = config.host.lower()
        hosts = _names(config.allowed_hosts)
        if not hosts and bound not in WILDCARDS:
            hosts = {host_of(bound)} | (set(LOOPBACK_NAMES) if is_loopback(bound) else set())
        self.hosts: frozenset[str] | None = frozenset(hosts) if hosts else None
        """None: any Host (bound to all addresses, no ``allowed_hosts``)."""
        origins = _names(config.allowed_origins)
        self.any_origin = "*" in origins
        self.origins = frozenset(o.rstrip("/") for o in origins if o != "*")
        self.dev_mode = dev_mode

    def host_allowed(self, host_header: str | None) -> bool:
        if self.hosts is None:
            return True
        return host_header is not None and host_of(host_header) in self.hosts

    def origin_allowed(self, origin: str, scheme: str, host_header: str | None) -> bool:
        origin = origin.strip().lower().rstrip("/")
        if self.any_origin or origin in self.origins:
            return True
        if host_header and origin == f"{scheme}://{host_header.strip().lower()}":
            return True
        parts = urlsplit(origin)
        return self.dev_mode and is_loopback(host_of(parts.netloc))


class OriginGuard:
    """ASGI middleware applying an :class:`OriginPolicy` to HTTP requests and WebSockets."""

    def __init__(self, app: ASGIApp, policy: OriginPolicy) -> None:
        self.app = app
        self.policy = policy

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        kind = scope["type"]
        if kind not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        sent = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        host = sent.get("host")
        problem = None
        if not self.policy.host_allowed(host):
            problem = (421, f"this server does not answer to the name {host!r}")
        else:
            origin = sent.get("origin")
            checked = kind == "websocket" or scope.get("method") in UNSAFE_METHODS
            scheme = "http" if scope.get("scheme") in ("http", "ws") else "https"
            if checked and origin and not self.policy.origin_allowed(origin, scheme, host):
                problem = (403, f"pages from {origin} may not use this server (allowed_origins)")
        if problem is None:
            await self.app(scope, receive, send)
            return
        status, reason = problem
        client = scope.get("client")
        log.warning(
            "refused %s path=%s peer=%s: %s", kind, scope.get("path"), client and client[0], reason
        )
        body = reason.encode()
        headers = [
            (b"content-type", b"text/plain; charset=utf-8"),
            (b"content-length", str(len(body)).encode()),
        ]
        if kind == "websocket":
            if "websocket.http.response" not in scope.get("extensions", {}):
                await send({"type": "websocket.close", "code": 1008, "reason": reason[:120]})
                return  # refused before the handshake completes: HTTP 403
            prefix = "websocket.http.response"
        else:
            prefix = "http.response"
        await send({"type": f"{prefix}.start", "status": status, "headers": headers})
        await send({"type": f"{prefix}.body", "body": body})
