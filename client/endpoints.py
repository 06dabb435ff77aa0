"""Where the Python clients connect: the server's WebSocket and HTTP URLs, and the opener.

A client is given a server base (``ws://127.0.0.1:8765``, ``http://host:port/``) or a full
endpoint; :func:`endpoint_url` makes the ``/ws/source`` or ``/ws/viewer`` URL of it and
:func:`http_base` the REST base. HTTP requests go through :data:`LOOPBACK_OPENER`, which, like
the WebSocket side, ignores proxies and follows no redirect (a viewer token must reach the
server it was given for and nowhere else).
"""

from __future__ import annotations

import errno
import urllib.error
import urllib.request
from typing import Any, Final
from urllib.parse import SplitResult, urlsplit, urlunsplit

from client.errors import ConnectError

URL_SCHEMES: Final = frozenset({"ws", "wss", "http", "https"})


def check_url(url: str) -> SplitResult:
    """``url`` split, once it is known to be a ws(s)/http(s) URL with a host and a valid port.

    Checked here rather than left to the connect, because ``urllib`` only rejects a bad port
    when ``.port`` is first read (deep inside the handshake) and then with a bare ValueError.

    Raises:
        ConnectError: another scheme, no host, or a port that is not a number in 1..65535.
    """
    parts = urlsplit(url)
    if parts.scheme not in URL_SCHEMES or not parts.hostname:
        raise ConnectError(f"{url!r} is not a ws:// or http:// URL with a host")
    try:
        port = parts.port
    except ValueError:
        port = 0
    if port == 0:
        shown = parts.netloc.rpartition(":")[2]
        raise ConnectError(f"{url}: port must be 1..65535, got {shown!r}")
    return parts


def endpoint_url(url: str, role: str) -> str:
    """``url`` as a ws(s) URL ending in ``/ws/{role}``.

    Accepts a server base (``ws://host:port``, ``http://host:port/``) or the full endpoint.
    """
    parts = check_url(url)
    scheme = {"http": "ws", "https": "wss", "ws": "ws", "wss": "wss"}[parts.scheme]
    path = parts.path.rstrip("/")
    if not path.endswith(f"/ws/{role}"):
        path = f"{path}/ws/{role}"
    return urlunsplit((scheme, parts.netloc, path, parts.query, ""))


def http_base(url: str) -> str:
    """The ``http(s)://host:port`` base of a ws or http URL (for the REST endpoints)."""
    parts = check_url(url)
    scheme = {"ws": "http", "wss": "https", "http": "http", "https": "https"}[parts.scheme]
    return urlunsplit((scheme, parts.netloc, "", "", ""))


class _NoRedirect(urllib.request.HTTPRedirectHandler):
    """Refuses redirects: the request carries the viewer token, which must go to the server
    it was given for and nowhere a redirect points."""

    def redirect_request(
        self, req: Any, fp: Any, code: int, msg: str, headers: Any, newurl: str
    ) -> None:
        raise urllib.error.HTTPError(
            req.full_url, code, f"redirected to {newurl}; not followed", headers, fp
        )


LOOPBACK_OPENER: Final = urllib.request.build_opener(urllib.request.ProxyHandler({}), _NoRedirect())
"""HTTP as the WebSocket side does it (``proxy=None``): straight to the server, whatever
``http_proxy`` says, and no redirects."""


def server_address(url: str) -> str:
    """``host:port`` of a ws/http URL, the default port filled in (``127.0.0.1:8765``)."""
    parts = urlsplit(url)
    port = parts.port or (443 if parts.scheme in ("wss", "https") else 80)
    host = parts.hostname or "?"
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def unreachable(url: str, exc: BaseException) -> str:
    """Why ``url``'s server could not be reached, with what to check, in words: e.g.
    ``"connection refused; is `facecast serve` running on 127.0.0.1:8765?"``.

    ``exc`` is the connect's error (an OSError, a TimeoutError or urllib's URLError around one).
    """
    import socket
    import ssl

    reason = exc.reason if isinstance(exc, urllib.error.URLError) else exc
    where = server_address(url)
    running = f"is `facecast serve` running on {where}?"
    if isinstance(reason, socket.gaierror):
        return f"unknown host {urlsplit(url).hostname!r}; check the host in the URL"
    if isinstance(reason, ssl.SSLError):
        return (
            f"TLS handshake failed ({reason.reason or reason}); a wss:// or https:// URL needs a "
            "server started with TLS, a plain server takes ws:// or http://"
        )
    if isinstance(reason, TimeoutError):
        return f"no answer in time; {running} (a firewall may also be dropping the connection)"
    if isinstance(reason, ConnectionRefusedError) or (
        isinstance(reason, OSError) and reason.errno == errno.ECONNREFUSED
    ):
        return f"connection refused; {running} (start it, or fix the port in the URL)"
    text = reason.strerror if isinstance(reason, OSError) and reason.strerror else str(reason)
    return f"{text}; {running}"
