"""Who may publish, watch and administer.

- A source publishes to one session with that session's token: configured
  (``[sessions.NAME] source_token``), the fallback ``source_token``, or issued at run time by
  ``POST /api/sessions/{id}/token`` (admin). A token for one session never opens another.
- Viewers are open unless ``viewer_token`` is set.
- Uploads and token issuing need ``admin_token``.
- Dev mode: listening on loopback with no token configured at all; then loopback peers may
  publish and administer without a token. On any other address the server refuses to start
  open (:meth:`Authenticator.check_startup`).

Tokens are compared with :func:`hmac.compare_digest` on their SHA-256 digests (equal length,
constant time) and are never logged nor put into error messages.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import secrets

from server.config import ServerConfig, is_loopback
from server.errors import AuthError, ConfigError

log = logging.getLogger(__name__)


def _digest(token: str) -> bytes:
    return hashlib.sha256(token.encode("utf-8")).digest()


def _matches(token: str | None, digest: bytes | None) -> bool:
    if token is None or digest is None:
        return False
    return hmac.compare_digest(_digest(token), digest)


class Authenticator:
    """Checks credentials; holds digests of the configured and issued tokens only."""

    def __init__(self, config: ServerConfig) -> None:
        self._listen_loopback = config.loopback
        self._dev_mode = config.loopback and not config.any_token
        self._fallback = _digest(config.source_token) if config.source_token else None
        self._viewer = _digest(config.viewer_token) if config.viewer_token else None
        self._admin = _digest(config.admin_token) if config.admin_token else None
        self._sessions: dict[str, bytes] = {
            name: _digest(s.source_token) for name, s in config.sessions.items() if s.source_token
        }

    @property
    def dev_mode(self) -> bool:
        """Loopback listener and no token configured: loopback peers need no token."""
        return self._dev_mode

    @staticmethod
    def check_startup(config: ServerConfig) -> None:
        """Refuse to run open on a non-loopback address."""
        if not config.loopback and not config.any_token:
            raise ConfigError(
                f"host {config.host} is not a loopback address and no token is configured: set "
                "admin_token (FACECAST_ADMIN_TOKEN / --admin-token) and session source tokens, "
                "or listen on 127.0.0.1"
            )

    def _dev_peer(self, peer_host: str | None) -> bool:
        return self._dev_mode and peer_host is not None and is_loopback(peer_host)

    def check_source(self, session: str, token: str | None, peer_host: str | None) -> None:
        """Raise :class:`AuthError` unless ``token`` may publish to ``session``."""
        if self._dev_peer(peer_host):
            return
        expected = self._sessions.get(session, self._fallback)
        if token is None or token == "":
            raise AuthError(f"session {session!r} needs a source token")
        if not _matches(token, expected):
            raise AuthError(f"the source token is not valid for session {session!r}")

    def check_viewer(self, session: str, token: str | None, peer_host: str | None) -> None:
        if self._viewer is None or self._dev_peer(peer_host):
            return
        if not _matches(token, self._viewer):
            raise AuthError(f"watching session {session!r} needs the viewer token")

    def check_reader(self, token: str | None, peer_host: str | None) -> None:
        """Raise :class:`AuthError` unless ``token`` may read the faces (geometry, heat-maps,
        FDP checks): with a viewer token configured, it or the admin token."""
        if self._viewer is None or self._dev_peer(peer_host):
            return
        if _matches(token, self._viewer) or (
            self._admin is not None and _matches(token, self._admin)
        ):
            return
        raise AuthError("reading faces needs the viewer token (Authorization: Bearer ...)")

    def check_admin(self, token: str | None, peer_host: str | None) -> None:
        if self._dev_peer(peer_host):
            return
        if self._admin is None:
            raise AuthError("no admin token is configured on this server")
        if not _matches(token, self._admin):
            raise AuthError("this needs the admin token (Authorization: Bearer ...)")

    def issue_source_token(self, session: str) -> str:
        """A fresh random token for ``session``; it replaces any earlier token of that session."""
        token = secrets.token_urlsafe(24)
        self._sessions[session] = _digest(token)
        # The token leaves only in the HTTP response; the log says that one was issued.
        log.info("source token issued session=%s", session)
        return token


def bearer(header: str | None) -> str | None:
    """The token of an ``Authorization: Bearer <token>`` header, or None."""
    if not header:
        return None
    scheme, _, value = header.partition(" ")
    if scheme.lower() != "bearer" or not value.strip():
        return None
    return value.strip()
