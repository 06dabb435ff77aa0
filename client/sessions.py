"""Which session a command talks to, and whether the server has it, asked before connecting.

The session comes from ``--session`` or from the URL's own ``?session=`` (the page's URL, pasted,
names its session that way); both given and different is an error. :func:`check_session_exists`
asks the server's ``GET /api/sessions`` (PROTOCOL.md, HTTP API) so that ``facecast view --session
nosuch`` is answered at once with the sessions there are, instead of after the whole ``--wait``.
"""

from __future__ import annotations

import json
import urllib.error
import urllib.request
from typing import Any, Final
from urllib.parse import parse_qs, urlsplit

from client.endpoints import LOOPBACK_OPENER, http_base, server_address, unreachable
from client.errors import ClientError, ConnectError

SESSIONS_TIMEOUT: Final = 3.0
"""Seconds to wait for the session list (a live server answers in milliseconds)."""

MAX_SESSIONS_BYTES: Final = 4 * 1024 * 1024
"""The largest session list read (thousands of sessions fit)."""


def url_query_value(url: str, name: str) -> str | None:
    """The URL's ``?name=`` value (the last one when repeated), or None when absent or empty."""
    values = parse_qs(urlsplit(url).query).get(name)
    return values[-1] if values and values[-1] else None


def session_of(url: str | None, given: str | None, default: str, option: str = "--url") -> str:
    """The session to use: ``given`` (``--session``), else the URL's ``?session=``, else
    ``default``.

    Raises:
        ClientError: ``--session`` and the URL's ``?session=`` name different sessions.
    """
    in_url = None if url is None else url_query_value(url, "session")
    if given is not None and in_url is not None and given != in_url:
        raise ClientError(
            f"--session {given} and {option} ...?session={in_url} name different sessions; "
            "give one of them"
        )
    return given or in_url or default


def fetch_sessions(url: str, token: str | None = None) -> list[dict[str, Any]] | None:
    """The server's sessions (``GET /api/sessions``: dicts with ``id`` and ``source_present``),
    or None when the server does not say (an error status, not JSON: an older or guarded server).

    Raises:
        ConnectError: the server cannot be reached (with what to check).
    """
    request = urllib.request.Request(
        f"{http_base(url)}/api/sessions", headers={"Accept": "application/json"}
    )
    if token:
        request.add_header("Authorization", f"Bearer {token}")
    try:
        with LOOPBACK_OPENER.open(request, timeout=SESSIONS_TIMEOUT) as response:
            body = response.read(MAX_SESSIONS_BYTES)
    except urllib.error.HTTPError as exc:
        exc.close()
        return None
    except (urllib.error.URLError, OSError) as exc:
        raise ConnectError(f"{url}: cannot connect: {unreachable(url, exc)}") from exc
    try:
        doc = json.loads(body)
    except ValueError:
        return None
    if not isinstance(doc, list):
        return None
    return [s for s in doc if isinstance(s, dict) and isinstance(s.get("id"), str)]


def describe_sessions(sessions: list[dict[str, Any]]) -> str:
    """``"demo (streaming), live (no source)"``, or ``"none"``."""
    if not sessions:
        return "none"
    parts = [
        f"{s['id']} ({'streaming' if s.get('source_present') else 'no source'})"
        for s in sorted(sessions, key=lambda s: str(s["id"]))
    ]
    return ", ".join(parts)


def check_session_exists(url: str, session: str, token: str | None = None) -> dict[str, Any] | None:
    """The server's entry for ``session`` (``id``, ``source_present`` …), or None when the
    server does not list its sessions (see :func:`fetch_sessions`).

    Raises:
        ConnectError: the server cannot be reached.
        ClientError: no session ``session`` on the server, naming the ones it has, at once.
    """
    sessions = fetch_sessions(url, token)
    if sessions is None:
        return None
    for entry in sessions:
        if entry["id"] == session:
            return entry
    raise ClientError(
        f"no session {session!r} on {server_address(url)}; the sessions there: "
        f"{describe_sessions(sessions)}. Give one with --session, or start a source on "
        f"{session!r} first (facecast replay FILE --session {session})"
    )
