"""Where a client connects: the endpoint and REST URLs made of what the user gave."""

from __future__ import annotations

import pytest

from client.endpoints import check_url, endpoint_url, http_base
from client.errors import ConnectError


@pytest.mark.parametrize(
    ("given", "role", "expected"),
    [
        ("ws://127.0.0.1:8765", "source", "ws://127.0.0.1:8765/ws/source"),
        ("http://127.0.0.1:8765/", "viewer", "ws://127.0.0.1:8765/ws/viewer"),
        ("ws://h:1/ws/viewer", "viewer", "ws://h:1/ws/viewer"),
        ("https://h/prefix", "source", "wss://h/prefix/ws/source"),
    ],
)
def test_endpoint_url(given: str, role: str, expected: str) -> None:
    assert endpoint_url(given, role) == expected


def test_http_base_and_bad_urls() -> None:
    assert http_base("ws://127.0.0.1:9/ws/viewer") == "http://127.0.0.1:9"
    with pytest.raises(ConnectError, match="not a ws"):
        endpoint_url("ftp://x", "source")


@pytest.mark.parametrize(
    ("url", "what"),
    [("ws://h:0", "port must be 1..65535"), ("ws://h:99999", "port must be"), ("ws://", "host")],
)
def test_a_bad_port_or_no_host_is_refused_before_connecting(url: str, what: str) -> None:
    with pytest.raises(ConnectError, match=what):
        check_url(url)


def test_unreachable_says_what_to_check() -> None:
    import socket
    import urllib.error

    from client.endpoints import server_address, unreachable

    url = "ws://127.0.0.1:9/ws/viewer"
    refused = ConnectionRefusedError(111, "Connection refused")
    assert unreachable(url, refused) == (
        "connection refused; is `facecast serve` running on 127.0.0.1:9? "
        "(start it, or fix the port in the URL)"
    )
    assert "running on 127.0.0.1:9" in unreachable(url, urllib.error.URLError(refused))
    assert unreachable(url, TimeoutError()).startswith("no answer in time; is `facecast serve`")
    assert unreachable("ws://nohost.invalid", socket.gaierror(-2, "Name unknown")) == (
        "unknown host 'nohost.invalid'; check the host in the URL"
    )
    assert server_address("wss://h") == "h:443"
    assert server_address("http://[::1]:8765/") == "[::1]:8765"
