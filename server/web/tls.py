"""HTTPS for ``facecast serve``: a certificate and key the user gives, checked before uvicorn
sees them, or a self-signed certificate made for this machine and kept between runs.

Browsers allow the camera only in a secure context: HTTPS, or a page from localhost. A
friend's browser on the LAN therefore needs HTTPS to capture. A self-signed certificate
gives it once the friend has accepted the browser's warning; production sits behind a
reverse proxy with a real certificate instead (``docker/compose.yaml``).

The self-signed certificate and its key are one PEM file (key first), written atomically, so
two servers starting at once never pair one's key with the other's certificate. It is made
again when it expires within :data:`RENEW_BEFORE` or does not name one of this machine's
current names and addresses (then with the old names too, so a laptop moving between two
networks settles on one certificate that covers both).
"""

from __future__ import annotations

import contextlib
import datetime as dt
import ipaddress
import os
import re
import socket
import ssl
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from protocol.files import os_error_reason
from server.config import ServerConfig
from server.errors import ConfigError

SELF_SIGNED_FILE = "self-signed.pem"
"""Key and certificate: what the server loads (owner-only)."""
PUBLIC_FILE = "self-signed.crt"
"""The certificate alone, to hand to friends: trusted in a browser or OS it removes the
warning, and Python clients take it as ``SSL_CERT_FILE``."""
VALID_FOR = dt.timedelta(days=397)
"""The longest lifetime browsers accept for a server certificate."""
RENEW_BEFORE = dt.timedelta(days=30)
MAX_NAMES = 48
"""Names a self-signed certificate keeps at most (the current ones always)."""
_DNS_NAME = re.compile(r"^[A-Za-z0-9](?:[A-Za-z0-9.-]{0,251}[A-Za-z0-9])?$")

ACCEPT_HINT = (
    "friends' browsers will warn that the connection is not private (the certificate is "
    "self-signed, made by this machine): that is expected",
    "to accept it: Chrome/Edge: Advanced, then 'Proceed to …'; Firefox: Advanced, then "
    "'Accept the Risk and Continue'; Safari: Show Details, then 'visit this website'; "
    "the camera works after that",
)
"""What ``--tls-self-signed`` prints, one line each."""


@dataclass(frozen=True)
class TlsFiles:
    """What uvicorn is given (``keyfile`` None: the key is in ``certfile``), and the lines
    ``facecast serve`` prints about it."""

    certfile: Path
    keyfile: Path | None
    notes: list[str] = field(default_factory=list)


def default_tls_dir(env: Mapping[str, str]) -> Path:
    """The per-user folder of the self-signed certificate."""
    data = env.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(data) / "facecast" / "tls"


def machine_names(addresses: Iterable[str]) -> list[str]:
    """What a certificate for this machine names: localhost, the host name (and its
    ``.local`` mDNS name), the loopback addresses and the IPv4 ones of ``addresses`` (the LAN's).

    Not the LAN's IPv6 addresses: privacy addresses change daily, and each change would make a
    new certificate and a new warning in every friend's browser (IPv6 friends use the names)."""
    names = ["localhost"]
    host = socket.gethostname()
    if _DNS_NAME.fullmatch(host) and host != "localhost":
        names.append(host)
        if "." not in host:
            names.append(f"{host}.local")
    names += ["127.0.0.1", "::1", *(a for a in addresses if ":" not in a)]
    return list(dict.fromkeys(names))


# --- the user's own files ---------------------------------------------------------------------
def _read_pem(path: Path, option: str) -> str:
    try:
        return path.read_text(encoding="ascii", errors="replace")
    except OSError as exc:  # the words every command uses (protocol/files.py)
        raise ConfigError(f"{option} {path}: {os_error_reason(exc)}") from None


def check_tls_files(cert: Path, key: Path) -> TlsFiles:
    """``cert`` and ``key`` as uvicorn will load them, or a one-line :class:`ConfigError`
    saying which file is wrong and what to do."""
    cert_text, key_text = _read_pem(cert, "--tls-cert"), _read_pem(key, "--tls-key")
    if "-----BEGIN CERTIFICATE-----" not in cert_text:
        raise ConfigError(
            f"--tls-cert {cert}: no PEM certificate in it (a '-----BEGIN CERTIFICATE-----' "
            "block); convert a DER file with: openssl x509 -in FILE -inform der -out cert.pem"
        )
    if "ENCRYPTED" in key_text:
        raise ConfigError(
            f"--tls-key {key}: the key is encrypted with a passphrase, which the server cannot "
            "ask for; decrypt it: openssl pkey -in KEY -out plain.key (and keep it private)"
        )
    if not re.search(r"-----BEGIN [A-Z ]*PRIVATE KEY-----", key_text):
        raise ConfigError(
            f"--tls-key {key}: no PEM private key in it (a '-----BEGIN PRIVATE KEY-----' "
            "block); did you swap --tls-cert and --tls-key?"
        )
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    try:
        context.load_cert_chain(cert, key)
    except ssl.SSLError as exc:
        if "KEY_VALUES_MISMATCH" in str(exc) or "key values mismatch" in str(exc):
            raise ConfigError(
                f"--tls-key {key} is not the key of --tls-cert {cert}: give the key the "
                "certificate was made with"
            ) from None
        raise ConfigError(
            f"--tls-cert {cert} / --tls-key {key}: not usable ({exc.reason or exc}); check "
            "both are PEM files of one certificate and its key"
        ) from None
    notes = [f"  HTTPS with {cert}"]
    expiry = _not_after(cert.read_bytes())
    if expiry is not None and expiry <= dt.datetime.now(dt.UTC):
        notes.append(f"  warning: the certificate expired on {expiry:%Y-%m-%d}: renew it")
    return TlsFiles(cert, key, notes)


def _not_after(pem: bytes) -> dt.datetime | None:
    from cryptography import x509

    try:
        return x509.load_pem_x509_certificate(pem).not_valid_after_utc
    except ValueError:
        return None


# --- the self-signed certificate ---------------------------------------------------------------
def _cached_names(pem: bytes, now: dt.datetime) -> list[str] | None:
    """The names of a cached certificate still good for a while (None: make a new one)."""
    from cryptography import x509
    from cryptography.hazmat.primitives.serialization import load_pem_private_key

    try:
        cert = x509.load_pem_x509_certificate(pem)
        load_pem_private_key(pem, password=None)
        sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except (ValueError, TypeError, x509.ExtensionNotFound):
        return None
    if cert.not_valid_after_utc - now < RENEW_BEFORE:
        return None
    dns = [str(n) for n in sans.get_values_for_type(x509.DNSName)]
    return dns + [str(a) for a in sans.get_values_for_type(x509.IPAddress)]


def make_self_signed(names: Sequence[str], now: dt.datetime) -> bytes:
    """A self-signed server certificate for ``names`` (host names and IP addresses), with
    its key first: PEM bytes. ECDSA P-256, valid for :data:`VALID_FOR` from ``now``."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    sans: list[x509.GeneralName] = []
    for name in names:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(name)))
        except ValueError:
            sans.append(x509.DNSName(name))
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"facecast on {names[0]}")])
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))  # a friend's clock may run behind
        .not_valid_after(now + VALID_FOR)
        .add_extension(x509.SubjectAlternativeName(sans), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
        .sign(key, hashes.SHA256())
    )
    key_pem = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    return key_pem + cert.public_bytes(serialization.Encoding.PEM)


def _write_atomically(path: Path, data: bytes, mode: int = 0o600) -> None:
    """Write ``data`` to ``path`` atomically with ``mode`` (default: its owner's only)."""
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".self-signed-", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as out:
            out.write(data)
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def fingerprint(pem: bytes) -> str:
    """The certificate's SHA-256 fingerprint as browsers show it (AB:CD:…)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes

    digest = x509.load_pem_x509_certificate(pem).fingerprint(hashes.SHA256())
    return ":".join(f"{b:02X}" for b in digest)


def self_signed(folder: Path, names: Sequence[str], now: dt.datetime | None = None) -> TlsFiles:
    """The self-signed certificate in ``folder`` for ``names``, made when missing, expiring or
    not naming all of ``names``; raises :class:`ConfigError` when the folder is unusable."""
    now = now or dt.datetime.now(dt.UTC)
    path = folder / SELF_SIGNED_FILE
    try:
        pem = path.read_bytes() if path.is_file() else b""
    except OSError as exc:
        raise ConfigError(f"tls_dir {folder}: cannot read {path.name} ({exc.strerror})") from None
    cached = _cached_names(pem, now) if pem else None
    made = cached is None or not set(names) <= set(cached)
    if made:
        kept = [n for n in cached or [] if n not in names]
        pem = make_self_signed([*names, *kept][: max(MAX_NAMES, len(names))], now)
        try:
            _write_atomically(path, pem)
        except OSError as exc:
            raise ConfigError(
                f"tls_dir {folder}: cannot keep the certificate there ({exc.strerror}); "
                "set FACECAST_TLS_DIR to a folder you can write"
            ) from None
    public = folder / PUBLIC_FILE
    cert_pem = pem[pem.index(b"-----BEGIN CERTIFICATE-----") :]
    with contextlib.suppress(OSError):  # a convenience: the server runs without it
        if not public.is_file() or public.read_bytes() != cert_pem:
            _write_atomically(public, cert_pem, 0o644)
    covered = ", ".join(names)
    notes = [
        f"  HTTPS with a self-signed certificate ({'made now' if made else 'kept'} in {path}) "
        f"for {covered}",
        f"  its SHA-256 fingerprint: {fingerprint(pem)}",
        *(f"  {line}" for line in ACCEPT_HINT),
        f"  for Python clients elsewhere (SSL_CERT_FILE=...), and for browsers or systems that "
        f"let one trust a certificate: give friends {public}, the certificate alone (never the "
        ".pem: it holds the private key)",
    ]
    return TlsFiles(path, None, notes)


def tls_for(
    config: ServerConfig, addresses: Sequence[str], env: Mapping[str, str]
) -> TlsFiles | None:
    """The certificate the server is to speak HTTPS with (None: plain HTTP).

    ``addresses`` are this machine's LAN addresses (``server.web.urls.lan_addresses``): a
    self-signed certificate names them, whatever address the server binds to.
    """
    if config.tls_cert is not None and config.tls_key is not None:
        return check_tls_files(config.tls_cert, config.tls_key)
    if config.tls_self_signed:
        return self_signed(config.tls_dir or default_tls_dir(env), machine_names(addresses))
    return None
