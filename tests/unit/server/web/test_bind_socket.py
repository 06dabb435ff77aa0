"""The listening socket: a port another program holds is refused with what to do."""

from __future__ import annotations

import socket

import pytest

from server.config import ServerConfig
from server.web.serve import bind_socket


def test_a_port_in_use_says_to_stop_the_other_server_or_pick_another_port() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(
            OSError, match=r"cannot listen on 127\.0\.0\.1:\d+: another program"
        ) as err:
            bind_socket(ServerConfig(host="127.0.0.1", port=port))
    assert "--port N" in str(err.value)
    assert "[Errno" not in str(err.value.strerror)


def test_a_free_port_is_bound() -> None:
    sock = bind_socket(ServerConfig(host="127.0.0.1", port=0))
    with sock:
        assert sock.getsockname()[0] == "127.0.0.1"
