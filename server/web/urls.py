"""Where a server is reached, and the URLs ``facecast serve`` prints once it listens.

A server bound to every address (``0.0.0.0`` or ``::``) is reached by friends at this
machine's LAN addresses, not at 127.0.0.1: :func:`lan_addresses` finds them without any
packet leaving the machine, and :func:`startup_lines` prints one URL per address, with the
scheme the server speaks and the query that opens the face it serves (``?mesh=<id>``).
"""

from __future__ import annotations

import contextlib
import ipaddress
import socket
from collections.abc import Iterable, Sequence
from urllib.parse import urlencode

from server.config import ServerConfig, is_loopback
from server.web.origins import WILDCARDS

"""Bind addresses that mean "every address of this machine"."""

ROUTE_PROBES = ("192.0.2.1", "2001:db8::1")
"""Documentation addresses (RFC 5737, RFC 3849): a UDP socket "connected" to one picks the
source address of the default route and sends nothing, so no packet leaves the machine."""

DEMO_SESSION = "demo"


def usable_lan_address(text: str) -> bool:
    """True for an address another machine could reach: not loopback, link-local (its
    interface would have to be named), multicast or unspecified."""
    try:
        address = ipaddress.ip_address(text.split("%", 1)[0])
    except ValueError:
        return False
    return not (
        address.is_loopback
        or address.is_link_local
        or address.is_multicast
        or address.is_unspecified
    )


def _route_source(probe: str) -> str | None:
    family = socket.AF_INET6 if ":" in probe else socket.AF_INET
    try:
        with socket.socket(family, socket.SOCK_DGRAM) as sock:
            sock.connect((probe, 9))
            return str(sock.getsockname()[0])
    except OSError:  # no route of that family (no network, no IPv6)
        return None


def _host_name_addresses() -> list[str]:
    with contextlib.suppress(OSError):
        infos = socket.getaddrinfo(socket.gethostname(), None, type=socket.SOCK_STREAM)
        return [str(info[4][0]) for info in infos]
    return []


def lan_addresses(ipv6: bool = True) -> list[str]:
    """This machine's addresses others on its network can reach, IPv4 first, no repeats.

    The default route's source address (per family) and the addresses the host name resolves
    to; an interface without a route or a name entry is not found (the machine's own network
    settings list it).
    """
    found = [_route_source(probe) for probe in ROUTE_PROBES if ipv6 or ":" not in probe]
    candidates = [a for a in found if a is not None] + _host_name_addresses()
    unique = list(dict.fromkeys(a for a in candidates if usable_lan_address(a)))
    if not ipv6:
        unique = [a for a in unique if ":" not in a]
    return sorted(unique, key=lambda a: ":" in a)


def url_host(host: str) -> str:
    """``host`` as it goes in a URL: IPv6 addresses in brackets."""
    return f"[{host}]" if ":" in host and not host.startswith("[") else host


def page_query(config: ServerConfig) -> str:
    """The query of the page URL that shows what this server serves, with its ``?``.

    The first ``--mesh`` face (``?mesh=<id>``, animated by the demo session when it runs),
    else the demo session; no query when there is neither (the page offers what exists).
    """
    params: dict[str, str] = {}
    if config.demo:
        params["session"] = DEMO_SESSION
    if config.faces:
        params["mesh"] = config.faces[0].face_id()
    return f"?{urlencode(params)}" if params else ""


def base_url(config: ServerConfig, host: str, port: int) -> str:
    """``scheme://host:port`` of the server at ``host``."""
    return f"{config.scheme}://{url_host(host)}:{port}"


def local_host(config: ServerConfig) -> str:
    """The address this machine itself reaches the server at."""
    return "127.0.0.1" if config.host in WILDCARDS else config.host


def network_hosts(config: ServerConfig, addresses: Sequence[str]) -> list[str]:
    """The addresses friends reach the server at: the LAN addresses when it listens on every
    address (IPv6 ones only on ``::``), nothing else (a named address is already the URL)."""
    if config.host not in WILDCARDS:
        return []
    return [a for a in addresses if config.host == "::" or ":" not in a]


def startup_lines(config: ServerConfig, port: int, addresses: Iterable[str]) -> list[str]:
    """What ``facecast serve`` prints when it listens.

    The first line (``facecast serving: URL``) is the contract scripts and tests read: the page
    on this machine. Then the page at each LAN address, the other ``--mesh`` faces and the
    API docs. ``addresses`` are this machine's LAN addresses (:func:`lan_addresses`).
    """
    query = page_query(config)
    local = base_url(config, local_host(config), port)
    lines = [f"facecast serving: {local}/{query}"]
    hosts = network_hosts(config, list(addresses))
    for host in hosts:
        lines.append(f"  on your network: {base_url(config, host, port)}/{query}")
    if config.host in WILDCARDS and not hosts:
        lines.append("  on your network: no LAN address found (is this machine on a network?)")
    if is_loopback(config.host):
        lines.append("  only this machine can connect: --host 0.0.0.0 lets your network in")
    elif not config.tls:
        lines.append(
            "  browsers elsewhere allow the camera only over HTTPS: --tls-self-signed "
            "(or --tls-cert/--tls-key)"
        )
    for spec in config.faces[1:]:
        other = {"session": DEMO_SESSION} if config.demo else {}
        other["mesh"] = spec.face_id()
        lines.append(f"  face {spec.face_id()}: {local}/?{urlencode(other)}")
    lines.append(f"  API docs: {local}/docs")
    return lines
