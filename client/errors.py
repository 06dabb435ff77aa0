"""Errors raised by the ``client`` package.

Hierarchy::

    ClientError               root of the client package
    +-- ConnectError          the server cannot be reached or refused the handshake
    +-- TrackingError         tracker input cannot be read or mapped to feature points
"""

from __future__ import annotations


class ClientError(Exception):
    """Root of every error the ``client`` package raises."""


class ConnectError(ClientError):
    """The server is unreachable, refused the subprotocol, or closed with an error."""


class TrackingError(ClientError):
    """Tracker input is unreadable or incomplete; the message names the file and item."""
