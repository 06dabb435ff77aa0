"""HTTPS files: the self-signed certificate (what it names, kept between runs, made again when
it must be) and one-line errors for certificate and key files that cannot work."""

from __future__ import annotations

import datetime as dt
import os
import ssl
import stat
from pathlib import Path

import pytest
from cryptography import x509

from server.config import ServerConfig
from server.errors import ConfigError
from server.web.tls import (
    PUBLIC_FILE,
    SELF_SIGNED_FILE,
    check_tls_files,
    default_tls_dir,
    machine_names,
    make_self_signed,
    self_signed,
    tls_for,
)

NOW = dt.datetime(2026, 6, 1, tzinfo=dt.UTC)
NAMES = ["localhost", "myhost", "127.0.0.1", "::1", "192.168.1.20"]


def sans(path: Path) -> set[str]:
    cert = x509.load_pem_x509_certificate(path.read_bytes())
    ext = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    return {str(n) for n in ext.get_values_for_type(x509.DNSName)} | {
        str(a) for a in ext.get_values_for_type(x509.IPAddress)
    }


def split_pem(pem: bytes, folder: Path, stem: str) -> tuple[Path, Path]:
    """The key and certificate of one self-signed PEM as two files (as users have them)."""
    marker = b"-----BEGIN CERTIFICATE-----"
    key, cert = pem[: pem.index(marker)], pem[pem.index(marker) :]
    (folder / f"{stem}.key").write_bytes(key)
    (folder / f"{stem}.crt").write_bytes(cert)
    return folder / f"{stem}.crt", folder / f"{stem}.key"


def test_self_signed_names_every_name_and_loads_as_a_server_certificate(tmp_path: Path) -> None:
    tls = self_signed(tmp_path, NAMES, NOW)
    assert tls.certfile == tmp_path / SELF_SIGNED_FILE
    assert tls.keyfile is None  # the key is in the same file
    assert sans(tls.certfile) == set(NAMES)
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    context.load_cert_chain(tls.certfile)  # what uvicorn does with ssl_certfile alone
    assert stat.S_IMODE(os.stat(tls.certfile).st_mode) == 0o600
    notes = "\n".join(tls.notes)
    assert "made now" in notes
    assert "192.168.1.20" in notes
    assert "not private" in notes  # the warning friends will see, said plainly
    assert "Proceed to" in notes  # and how to get past it
    public = tmp_path / PUBLIC_FILE  # what friends may be given: the certificate alone
    assert b"PRIVATE KEY" not in public.read_bytes()
    assert x509.load_pem_x509_certificate(public.read_bytes()) == x509.load_pem_x509_certificate(
        tls.certfile.read_bytes()
    )
    assert stat.S_IMODE(os.stat(public).st_mode) == 0o644
    assert str(public) in notes


def test_self_signed_is_kept_between_runs(tmp_path: Path) -> None:
    first = self_signed(tmp_path, NAMES, NOW)
    pem = first.certfile.read_bytes()
    again = self_signed(tmp_path, NAMES[:3], NOW + dt.timedelta(days=100))
    assert again.certfile.read_bytes() == pem  # friends need not accept a new one
    assert "kept" in again.notes[0]


def test_self_signed_is_made_again_for_a_new_address_keeping_the_old(tmp_path: Path) -> None:
    self_signed(tmp_path, NAMES, NOW)
    moved = self_signed(tmp_path, [*NAMES[:4], "10.0.0.9"], NOW)
    assert "made now" in moved.notes[0]
    assert sans(moved.certfile) == {*NAMES, "10.0.0.9"}


def test_self_signed_is_made_again_before_it_expires(tmp_path: Path) -> None:
    pem = self_signed(tmp_path, NAMES, NOW).certfile.read_bytes()
    later = self_signed(tmp_path, NAMES, NOW + dt.timedelta(days=380))
    assert later.certfile.read_bytes() != pem
    cert = x509.load_pem_x509_certificate(later.certfile.read_bytes())
    assert cert.not_valid_after_utc > NOW + dt.timedelta(days=700)


def test_a_damaged_cached_certificate_is_replaced(tmp_path: Path) -> None:
    (tmp_path / SELF_SIGNED_FILE).write_text("garbage", encoding="ascii")
    tls = self_signed(tmp_path, NAMES, NOW)
    assert sans(tls.certfile) == set(NAMES)


def test_an_unwritable_tls_dir_is_a_one_line_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("", encoding="ascii")
    with pytest.raises(ConfigError, match="FACECAST_TLS_DIR") as err:
        self_signed(blocker / "tls", NAMES, NOW)
    assert "\n" not in str(err.value)


def test_machine_names_cover_localhost_loopback_and_the_lan() -> None:
    names = machine_names(["192.168.1.20"])
    assert names[:1] == ["localhost"]
    assert {"127.0.0.1", "::1", "192.168.1.20"} <= set(names)
    assert len(names) == len(set(names))


def test_machine_names_leave_out_lan_ipv6_addresses_which_change_daily() -> None:
    names = machine_names(["192.168.1.20", "2001:db8::5e1f:1"])
    assert "192.168.1.20" in names
    assert "2001:db8::5e1f:1" not in names
    assert "::1" in names  # loopback stays


def test_default_tls_dir_is_per_user() -> None:
    assert default_tls_dir({"XDG_DATA_HOME": "/data"}) == Path("/data/facecast/tls")
    assert default_tls_dir({}) == Path.home() / ".local/share/facecast/tls"


def test_given_files_that_belong_together_are_used(tmp_path: Path) -> None:
    cert, key = split_pem(make_self_signed(NAMES, NOW), tmp_path, "site")
    tls = check_tls_files(cert, key)
    assert (tls.certfile, tls.keyfile) == (cert, key)


def _message(cert: Path, key: Path) -> str:
    with pytest.raises(ConfigError) as err:
        check_tls_files(cert, key)
    text = str(err.value)
    assert "\n" not in text
    return text


def test_missing_or_unreadable_files_say_which(tmp_path: Path) -> None:
    cert, key = split_pem(make_self_signed(NAMES, NOW), tmp_path, "site")
    missing = tmp_path / "nope.crt"
    assert _message(missing, key).startswith(f"--tls-cert {missing}: no such file")
    assert "--tls-key" in _message(cert, tmp_path / "nope.key")
    assert _message(tmp_path, key) == f"--tls-cert {tmp_path}: is a folder; give a file inside it"
    if os.geteuid() != 0:  # root reads any file
        key.chmod(0)
        assert "permission denied" in _message(cert, key)


def test_wrong_contents_say_what_to_do(tmp_path: Path) -> None:
    cert, key = split_pem(make_self_signed(NAMES, NOW), tmp_path, "site")
    assert "did you swap" in _message(cert, cert)
    assert "no PEM certificate" in _message(key, key)
    encrypted = tmp_path / "enc.key"
    encrypted.write_text(
        "-----BEGIN ENCRYPTED PRIVATE KEY-----\nAAAA\n-----END ENCRYPTED PRIVATE KEY-----\n",
        encoding="ascii",
    )
    assert "passphrase" in _message(cert, encrypted)


def test_a_key_of_another_certificate_is_a_mismatch(tmp_path: Path) -> None:
    cert, _ = split_pem(make_self_signed(NAMES, NOW), tmp_path, "one")
    _, other_key = split_pem(make_self_signed(NAMES, NOW), tmp_path, "two")
    assert "is not the key of" in _message(cert, other_key)


def test_tls_for_picks_the_given_files_the_self_signed_one_or_none(tmp_path: Path) -> None:
    assert tls_for(ServerConfig(), [], {}) is None
    made = tls_for(ServerConfig(tls_self_signed=True, tls_dir=tmp_path / "tls"), [], {})
    assert made is not None
    assert made.certfile == tmp_path / "tls" / SELF_SIGNED_FILE
    cert, key = split_pem(made.certfile.read_bytes(), tmp_path, "own")
    given = tls_for(ServerConfig(tls_cert=cert, tls_key=key), [], {})
    assert given is not None
    assert given.keyfile == key
