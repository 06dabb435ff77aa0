"""Errors raised by the ``client`` package.

Hierarchy::

    ClientError               root of the client package
    +-- ConnectError          the server cannot be reached or dropped the connection
    |   +-- ServerRefused     the server refused this client, or broke protocol v1 (never retried)
    +-- TrackingError         tracker input cannot be read or mapped to feature points
"""

from __future__ import annotations

from protocol.errors import CloseCode


class ClientError(Exception):
    """Root of every error the ``client`` package raises."""


class ConnectError(ClientError):
    """The server is unreachable, refused the subprotocol, or closed with an error."""


class ServerRefused(ConnectError):
    """The server refused this client: bad token, wrong subprotocol, or a protocol violation.

    Attributes:
        url: the WebSocket URL.
        close_code: WebSocket close code (1008 = auth/policy, 1002 = protocol ...), or None.
        reason: the close reason or the server's ``error`` message.
        http_status: the HTTP status when the upgrade itself was refused, else None.
        retry_after: seconds the refusal's ``Retry-After`` asked the client to wait (capped at
            :data:`client.connection.RETRY_AFTER_CAP`), else None.
    """

    def __init__(
        self,
        url: str,
        reason: str,
        *,
        close_code: int | None = None,
        http_status: int | None = None,
        retry_after: float | None = None,
    ) -> None:
        self.url = url
        self.close_code = close_code
        self.reason = reason
        self.http_status = http_status
        self.retry_after = retry_after
        what = (
            f"HTTP {http_status}"
            if http_status is not None
            else f"close code {close_code}"
            if close_code is not None
            else "refused"
        )
        # 1008 also means "no such mesh" or "too fast": the token hint only where a credential
        # is what failed (the server's auth refusals all name the token).
        hint = ""
        if http_status in (401, 403) or (
            close_code == CloseCode.POLICY_VIOLATION and "token" in reason.lower()
        ):
            hint = " (check --token / the server's auth settings)"
        super().__init__(f"{url}: server refused the connection ({what}): {reason}{hint}")


class TrackingError(ClientError):
    """Tracker input is unreadable or incomplete; the message names the file and item."""
