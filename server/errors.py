"""Errors raised by the ``server`` package.

Hierarchy::

    ServerError               root of the server package
    +-- MeshError             a mesh file cannot be loaded or is not a usable face mesh
    +-- FdpError              an FDP file (feature points, rigid parts) is invalid for its mesh
    +-- WeightsError          weights cannot be computed or a cache entry is unusable
    +-- ConfigError           server configuration is invalid
    +-- AuthError             a credential is missing or wrong (never carries the secret)
    +-- BenchError            a benchmark's input (e.g. a track file) is unusable
"""

from __future__ import annotations


class ServerError(Exception):
    """Root of every error the ``server`` package raises."""


class MeshError(ServerError):
    """A mesh file cannot be loaded or is unusable; the message names the file and the item."""


class FdpError(ServerError):
    """An FDP file is invalid; the message names the file, the item and the fix."""


class WeightsError(ServerError):
    """Deformation weights cannot be computed, or a cached operator does not match."""


class ConfigError(ServerError):
    """A server setting is invalid; the message names the setting."""


class AuthError(ServerError):
    """A request lacks the right credential. Never includes the token itself."""


class BenchError(ServerError):
    """A benchmark cannot run on what it was given; the message names the file and the fix."""
