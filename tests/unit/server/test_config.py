"""The HTTPS settings: certificate and key together, not with a self-signed one; the scheme
the URLs then carry."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.config import ServerConfig, load_config
from server.errors import ConfigError


def test_certificate_without_key_names_both_options() -> None:
    with pytest.raises(ConfigError, match="--tls-cert FILE and --tls-key FILE"):
        ServerConfig(tls_cert=Path("cert.pem"))
    with pytest.raises(ConfigError, match="tls_key is given without tls_cert"):
        ServerConfig(tls_key=Path("key.pem"))


def test_own_certificate_and_self_signed_exclude_each_other() -> None:
    with pytest.raises(ConfigError, match="not both"):
        ServerConfig(tls_cert=Path("c.pem"), tls_key=Path("k.pem"), tls_self_signed=True)


def test_tls_settings_come_from_the_environment() -> None:
    config = load_config(
        env={"FACECAST_TLS_SELF_SIGNED": "1", "FACECAST_TLS_DIR": "/somewhere/tls"}
    )
    assert config.tls_self_signed
    assert config.tls_dir == Path("/somewhere/tls")


def test_the_scheme_is_the_one_the_server_speaks() -> None:
    assert ServerConfig().scheme == "http"
    tls = ServerConfig(tls_cert=Path("c.pem"), tls_key=Path("k.pem"))
    assert tls.scheme == "https"
