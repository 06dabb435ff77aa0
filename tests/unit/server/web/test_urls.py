"""The URLs ``facecast serve`` prints: the scheme it speaks, the LAN addresses when it
listens on every address, the face it serves (``?mesh=<id>``), nothing for a demo it does not
run."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.config import FaceSpec, ServerConfig
from server.web import urls
from server.web.urls import lan_addresses, page_query, startup_lines, usable_lan_address

LAN = ["192.168.1.20", "fd00::5"]
GRETA = FaceSpec(Path("heads/greta_head.obj"), Path("heads/greta_FDPs.txt"))
OTHER = FaceSpec(Path("heads/alice.obj"), Path("heads/alice.fdp"))


def test_page_query_opens_the_demo_or_the_first_given_face() -> None:
    assert page_query(ServerConfig()) == "?session=demo"
    assert page_query(ServerConfig(faces=(GRETA,))) == "?session=demo&mesh=greta_head"
    assert page_query(ServerConfig(demo=False, faces=(GRETA,))) == "?mesh=greta_head"
    assert page_query(ServerConfig(demo=False)) == ""


def test_loopback_server_prints_its_page_and_how_to_let_the_network_in() -> None:
    lines = startup_lines(ServerConfig(), 8765, LAN)
    assert lines[0] == "facecast serving: http://127.0.0.1:8765/?session=demo"
    assert not any("on your network" in line for line in lines)
    assert any("--host 0.0.0.0" in line for line in lines)
    assert lines[-1] == "  API docs: http://127.0.0.1:8765/docs"


def test_all_ipv4_addresses_print_the_lan_urls_and_the_loopback_one() -> None:
    config = ServerConfig(host="0.0.0.0", source_token="a-source-token")
    lines = startup_lines(config, 9000, LAN)
    assert lines[0] == "facecast serving: http://127.0.0.1:9000/?session=demo"
    network = [line for line in lines if "on your network" in line]
    assert network == ["  on your network: http://192.168.1.20:9000/?session=demo"]
    # over plain HTTP a friend's browser refuses the camera: say what to do
    assert any("--tls-self-signed" in line for line in lines)


def test_all_addresses_print_ipv6_urls_in_brackets_with_https() -> None:
    config = ServerConfig(host="::", source_token="a-source-token", tls_self_signed=True)
    lines = startup_lines(config, 9000, LAN)
    assert lines[0] == "facecast serving: https://127.0.0.1:9000/?session=demo"
    network = [line.split(": ", 1)[1] for line in lines if "on your network" in line]
    assert network == [
        "https://192.168.1.20:9000/?session=demo",
        "https://[fd00::5]:9000/?session=demo",
    ]
    assert not any("--tls-self-signed" in line for line in lines)  # already HTTPS


def test_no_lan_address_is_said_not_hidden() -> None:
    config = ServerConfig(host="0.0.0.0", source_token="a-source-token")
    lines = startup_lines(config, 9000, [])
    assert any("no LAN address found" in line for line in lines)


def test_given_faces_print_their_urls_and_no_demo_prints_no_demo_url() -> None:
    config = ServerConfig(demo=False, faces=(GRETA, OTHER))
    lines = startup_lines(config, 8765, [])
    assert lines[0] == "facecast serving: http://127.0.0.1:8765/?mesh=greta_head"
    assert "  face alice: http://127.0.0.1:8765/?mesh=alice" in lines
    assert not any("demo" in line for line in lines)
    bare = startup_lines(ServerConfig(demo=False), 8765, [])
    assert bare[0] == "facecast serving: http://127.0.0.1:8765/"
    assert not any("demo" in line for line in bare)


def test_a_named_address_is_the_url_itself() -> None:
    config = ServerConfig(host="192.168.1.20", source_token="a-source-token")
    lines = startup_lines(config, 8765, LAN)
    assert lines[0] == "facecast serving: http://192.168.1.20:8765/?session=demo"
    assert not any("on your network" in line for line in lines)


@pytest.mark.parametrize(
    ("address", "usable"),
    [
        ("192.168.1.20", True),
        ("10.0.0.7", True),
        ("2a01:4f8::1", True),
        ("127.0.1.1", False),  # Debian's host name entry
        ("::1", False),
        ("169.254.3.4", False),
        ("fe80::1%eth0", False),
        ("0.0.0.0", False),
        ("not an address", False),
    ],
)
def test_usable_lan_address(address: str, usable: bool) -> None:
    assert usable_lan_address(address) is usable


def test_lan_addresses_keep_reachable_ones_ipv4_first(monkeypatch: pytest.MonkeyPatch) -> None:
    routes = {"192.0.2.1": "10.1.2.3", "2001:db8::1": "2a01:4f8::7"}
    monkeypatch.setattr(urls, "_route_source", routes.get)
    monkeypatch.setattr(
        urls, "_host_name_addresses", lambda: ["127.0.1.1", "fe80::1", "10.1.2.3", "192.168.5.5"]
    )
    assert lan_addresses() == ["10.1.2.3", "192.168.5.5", "2a01:4f8::7"]
    assert lan_addresses(ipv6=False) == ["10.1.2.3", "192.168.5.5"]


def test_lan_addresses_of_this_machine_are_usable() -> None:
    # the real lookups: whatever they find (maybe nothing, offline) must be reachable kinds
    assert all(usable_lan_address(a) for a in lan_addresses())
