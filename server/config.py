"""Typed server configuration: defaults < ``facecast.toml`` < ``FACECAST_*`` environment < CLI.

Every setting has one name used in all three places: ``port`` in the TOML file is
``FACECAST_PORT`` in the environment and ``--port`` on the command line. Per-session source
tokens live in TOML tables (``[sessions.NAME] source_token = "..."``) or in
``FACECAST_SESSION_<NAME>_TOKEN``; faces in ``[[faces]] mesh = ... fdp = ...`` tables, in
``FACECAST_FACES=MESH=FDP:MESH=FDP`` or as ``--mesh M --fdp F`` pairs (all of them add up).
Values are checked when the configuration is built, and a :class:`~server.errors.ConfigError`
names the setting, where it came from and what is allowed.
"""

from __future__ import annotations

import ipaddress
import math
import os
import re
import threading
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from server.errors import ConfigError

DEFAULT_PORT = 8765
SESSION_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
"""Session and face ids: URL- and file-name-safe, no path separators, no leading dot."""

CODECS = ("f32", "q16", "q16z")
REDIS_SCHEMES = ("redis://", "rediss://", "unix://")
WEIGHT_MODES = ("faithful", "robust", "continuous")
"""The modes of ``server.core.weights.params.Mode`` (kept here: reading a config stays light)."""

SEMANTICS: tuple[str, ...] = ("calibrated", "standard")
"""The named FAP semantics (``protocol.semantics``); any other value is a file."""
EVENT_LOOPS = ("auto", "asyncio", "uvloop")


@dataclass(frozen=True, slots=True)
class FaceSpec:
    """A face to load at start-up: mesh and FDP files; ``id`` defaults to the mesh stem."""

    mesh: Path
    fdp: Path
    id: str = ""

    def face_id(self) -> str:
        return self.id or self.mesh.stem


@dataclass(frozen=True, slots=True)
class SessionConfig:
    """A configured session; ``source_token`` authorises publishing to it."""

    name: str
    source_token: str | None = None


@dataclass(frozen=True, slots=True)
class ServerConfig:
    """Everything ``facecast serve`` can be told. Times in seconds, sizes in bytes."""

    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    demo: bool = True
    faces: tuple[FaceSpec, ...] = ()
    sessions: Mapping[str, SessionConfig] = field(default_factory=dict)
    source_token: str | None = None
    """Fallback token for sessions without a token of their own."""
    viewer_token: str | None = None
    admin_token: str | None = None
    record_dir: Path | None = None
    cache_dir: Path | None = None
    web_dir: Path | None = None
    weights_mode: str = "robust"
    semantics: str = "calibrated"
    """What each FAP does to the feature points (protocol.semantics): ``calibrated`` (the
    shipped semantics fitted on real takes, docs/TRACKING.md §11), ``standard`` (MPEG-4's one
    point, one axis per FAP, as Xface and Greta players have it), or a facecast-semantics/1
    file. ``mesh_info.semantics`` tells viewers which."""
    default_codec: str = "q16z"
    max_message_bytes: int = 64 * 1024
    """Largest WebSocket message accepted from a client (a FAP frame is a few hundred bytes)."""
    max_upload_bytes: int = 64 * 1024 * 1024
    weights_processes: int = 1
    """Uploaded faces are parsed and their weights computed in child processes (off the
    server's event loop and GIL), at most this many at once: each takes a core while it runs.
    Further uploads wait in state ``loading``, stage ``queued``. 0: no child processes;
    uploads load one at a time in a thread of the server, holding the GIL the event loop
    needs (live sessions stall for tens of ms per 100k vertices; see ``facecast bench
    upload``). For where child processes are not allowed."""
    weights_standby: bool = True
    """Keep one child process started and warmed up for the next upload (with
    ``weights_processes`` >= 1): a 100k-vertex upload is then ready ~0.8 s sooner, for
    ~190 MB of memory held by the idle child (``facecast bench upload``)."""
    weights_timeout: float = 600.0
    """Seconds an upload's child process may run before it is stopped and the upload fails
    (a 1M-vertex face takes 5-10 s here): one stuck upload must not hold the slot forever."""
    handshake_timeout: float = 10.0
    """Seconds from a TCP accept to a whole request head (a WebSocket's upgrade request):
    a connection that sends nothing, or its head byte by byte, is closed after it."""
    hello_timeout: float = 5.0
    source_idle_timeout: float = 30.0
    direct_io: bool = True
    """Below ASGI where the server offers it (facecast's uvicorn protocol): frames framed once
    and written to viewers' transports, source frames taken as they are parsed. False: plain
    ASGI send/receive (slower; for diagnosis, or another ASGI server)."""
    viewer_stall_timeout: float = 30.0
    """A viewer whose socket accepts nothing for this long (it stopped reading) is dropped."""
    max_source_fps: float = 120.0
    rate_slack: float = 1.5
    """A source may exceed its declared fps by this factor before frames are dropped."""
    offload_vertices: int = 5000
    """Faces with more vertices are deformed in a worker thread, off the event loop."""
    deform_threads: int = 2
    shutdown_drain: float = 2.0
    metrics_cache: float = 1.0
    """Seconds a rendered ``/metrics`` body is served again (0: render every scrape): a
    flood of scrapes then costs one render per period."""
    max_connections_per_host: int = 256
    """Open WebSocket connections one peer address may hold, and, separately, connections it
    may have in their handshake (accepted, request head not complete) (0: no limits; behind a
    proxy every peer has its address). A load generator on this machine needs more: raise
    it (FACECAST_MAX_CONNECTIONS_PER_HOST)."""
    max_sessions: int = 256
    """Sessions with a source (or that had one) kept at once; idle ones (no source, no viewer)
    are evicted to make room. Sessions that only ever had viewers do not count: they may be
    4 times as many, so viewers on made-up names never lock sources out."""
    send_buffer_bytes: int = 256 * 1024
    """Kernel send buffer per connection: bounds what a stalled viewer can have in flight
    (memory and latency); above it the viewer's mailbox starts replacing frames."""
    log_level: str = "info"
    event_loop: str = "auto"
    """``uvloop`` (libuv; fewer µs of loop and socket overhead per message), ``asyncio`` (the
    standard loop), or ``auto``: uvloop when it is installed."""
    redis: str | None = None
    """``redis://HOST:PORT/DB``: share sessions with other nodes through this Redis server."""
    node_id: str | None = None
    """This node's name among the nodes sharing a Redis (default: host name and pid)."""
    redis_heartbeat: float = 1.0
    """Seconds between registry/claim refreshes; a dead node's claims lapse after ~3 of them."""
    allowed_hosts: str | None = None
    """Comma-separated names the ``Host`` header may carry (default: the bound address, plus
    ``localhost`` names on loopback; any when bound to all addresses). Others get 421: a DNS
    rebinding page reaches the server under its own name."""
    allowed_origins: str | None = None
    """Comma-separated origins (``https://app.example``) whose pages may open WebSockets and
    send state-changing requests, beside the server's own origin (and, in dev mode, pages
    served from localhost). ``*`` allows any."""
    tls_cert: Path | None = None
    """PEM certificate (chain) to serve HTTPS and WSS with, given with ``tls_key``."""
    tls_key: Path | None = None
    """The unencrypted PEM private key of ``tls_cert``."""
    tls_self_signed: bool = False
    """Serve HTTPS with a self-signed certificate made for this machine (its names and LAN
    addresses) and kept in ``tls_dir``: browsers warn once, then allow the camera."""
    tls_dir: Path | None = None
    """Where the self-signed certificate is kept (default: the per-user data folder,
    ``$XDG_DATA_HOME/facecast/tls`` or ``~/.local/share/facecast/tls``)."""

    def __post_init__(self) -> None:
        _check(self)

    @property
    def loopback(self) -> bool:
        """True when the server listens on loopback only (dev mode is possible)."""
        return is_loopback(self.host)

    @property
    def any_token(self) -> bool:
        return bool(
            self.source_token
            or self.viewer_token
            or self.admin_token
            or any(s.source_token for s in self.sessions.values())
        )

    @property
    def tls(self) -> bool:
        """True when the server speaks HTTPS (a certificate given or self-signed)."""
        return self.tls_self_signed or self.tls_cert is not None

    @property
    def scheme(self) -> str:
        return "https" if self.tls else "http"


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


_SIMPLE = {
    f.name: f
    for f in fields(ServerConfig)
    if f.name not in ("faces", "sessions")  # structured, handled separately
}
_PATHS = {"record_dir", "cache_dir", "web_dir", "tls_cert", "tls_key", "tls_dir"}
_FLOATS = {
    "handshake_timeout",
    "hello_timeout",
    "source_idle_timeout",
    "viewer_stall_timeout",
    "max_source_fps",
    "rate_slack",
    "shutdown_drain",
    "metrics_cache",
    "redis_heartbeat",
    "weights_timeout",
}
_INTS = {
    "port",
    "max_message_bytes",
    "max_upload_bytes",
    "weights_processes",
    "offload_vertices",
    "deform_threads",
    "send_buffer_bytes",
    "max_sessions",
    "max_connections_per_host",
}
_BOOLS = {"demo", "direct_io", "weights_standby", "tls_self_signed"}


def _check(cfg: ServerConfig) -> None:
    def bad(name: str, why: str) -> ConfigError:
        return ConfigError(f"setting {name} = {getattr(cfg, name)!r}: {why}")

    if not 0 <= cfg.port <= 65535:
        raise bad("port", "must be 0..65535 (0 picks a free port)")
    if not cfg.host:
        raise bad("host", "must be an address or host name")
    if cfg.default_codec not in CODECS:
        raise bad("default_codec", f"must be one of {', '.join(CODECS)}")
    if cfg.weights_mode not in WEIGHT_MODES:
        raise bad("weights_mode", f"must be one of {', '.join(WEIGHT_MODES)}")
    if cfg.semantics not in SEMANTICS and not Path(cfg.semantics).is_file():
        raise bad(
            "semantics",
            f"must be {' or '.join(SEMANTICS)}, or a facecast-semantics/1 file that exists",
        )
    for name in (
        "max_message_bytes",
        "max_upload_bytes",
        "deform_threads",
        "send_buffer_bytes",
        "max_sessions",
    ):
        if getattr(cfg, name) < 1:
            raise bad(name, "must be a positive integer")
    for name in ("offload_vertices", "max_connections_per_host", "weights_processes"):
        if getattr(cfg, name) < 0:
            raise bad(name, "must be >= 0")
    for name in (
        "handshake_timeout",
        "hello_timeout",
        "source_idle_timeout",
        "viewer_stall_timeout",
        "max_source_fps",
        "shutdown_drain",
        "weights_timeout",
    ):
        value = getattr(cfg, name)
        # finite and within what a timer can wait for (inf would end in an OverflowError)
        if not (value > 0 and math.isfinite(value) and value <= threading.TIMEOUT_MAX):
            raise bad(name, "must be a positive, finite number of seconds (or fps)")
    if not (0.0 <= cfg.metrics_cache <= 60.0):
        raise bad("metrics_cache", "must be 0 to 60 seconds")
    if not cfg.rate_slack >= 1.0:
        raise bad("rate_slack", "must be >= 1.0")
    if cfg.redis is not None and not cfg.redis.startswith(REDIS_SCHEMES):
        raise bad("redis", "must be a redis://HOST:PORT/DB (or rediss://, unix://) URL")
    if cfg.node_id is not None and not SESSION_NAME.fullmatch(cfg.node_id):
        raise bad("node_id", "use 1..64 of [A-Za-z0-9_.-], starting with a letter or digit")
    if not 0.05 <= cfg.redis_heartbeat <= 60.0:
        raise bad("redis_heartbeat", "must be 0.05..60 seconds")
    if cfg.log_level.lower() not in ("debug", "info", "warning", "error"):
        raise bad("log_level", "must be debug, info, warning or error")
    if cfg.event_loop not in EVENT_LOOPS:
        raise bad("event_loop", f"must be one of {', '.join(EVENT_LOOPS)}")
    _check_tls(cfg)
    for name, session in cfg.sessions.items():
        if not SESSION_NAME.fullmatch(name):
            raise ConfigError(
                f"session name {name!r} is invalid: use letters, digits, '_', '-', '.' (max 64)"
            )
        if session.source_token is not None and len(session.source_token) < 8:
            raise ConfigError(f"sessions.{name}.source_token is too short: use >= 8 characters")
    for name in ("source_token", "viewer_token", "admin_token"):
        token = getattr(cfg, name)
        if token is not None and len(token) < 8:
            raise ConfigError(f"setting {name} is too short: use at least 8 characters")
    ids = [f.face_id() for f in cfg.faces]
    for face, face_id in zip(cfg.faces, ids, strict=True):
        if not SESSION_NAME.fullmatch(face_id):
            raise ConfigError(
                f"face id {face_id!r} (from {face.mesh}) is not a safe id: rename the file to "
                "1..64 of letters, digits, '_', '-', '.', or give it one in facecast.toml "
                "([[faces]] mesh = ..., fdp = ..., id = ...)"
            )
    if len(set(ids)) != len(ids):
        raise ConfigError(f"two faces share an id: {sorted(ids)}; rename one mesh file")


def _check_tls(cfg: ServerConfig) -> None:
    """Certificate and key come together, and not with a self-signed certificate (whether
    the files are usable is checked when the server starts: server.web.tls)."""
    if (cfg.tls_cert is None) != (cfg.tls_key is None):
        given, missing = ("tls_cert", "tls_key") if cfg.tls_key is None else ("tls_key", "tls_cert")
        raise ConfigError(
            f"setting {given} is given without {missing}: give both --tls-cert FILE and "
            "--tls-key FILE (the certificate and its private key), or --tls-self-signed"
        )
    if cfg.tls_self_signed and cfg.tls_cert is not None:
        raise ConfigError(
            "settings tls_self_signed and tls_cert are both given: use your certificate "
            "(--tls-cert/--tls-key) or a self-signed one (--tls-self-signed), not both"
        )


def _coerce(name: str, value: Any, origin: str) -> Any:
    """Turn a TOML value or an environment string into the setting's type."""
    try:
        if name in _BOOLS:
            if isinstance(value, bool):
                return value
            text = str(value).strip().lower()
            if text in ("1", "true", "yes", "on"):
                return True
            if text in ("0", "false", "no", "off"):
                return False
            raise ValueError("expected true/false")
        if name in _INTS:
            if isinstance(value, bool | float):
                raise ValueError("expected an integer")
            return int(value)
        if name in _FLOATS:
            if isinstance(value, bool):
                raise ValueError("expected a number")
            return float(value)
        if name in _PATHS:
            if value is None or value == "":
                return None
            if not isinstance(value, str | os.PathLike):  # record_dir = false: no ./False
                raise ValueError("expected a folder path (a string)")
            return Path(value)
        if value is None:
            return None
        if not isinstance(value, str):
            raise ValueError("expected a string")
        return value
    except ValueError as exc:
        raise ConfigError(f"setting {name} from {origin}: {value!r} is invalid ({exc})") from None


def _from_table(table: Mapping[str, Any], origin: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in table.items():
        name = key.replace("-", "_")
        if name == "sessions":
            if not isinstance(value, Mapping):
                raise ConfigError(f"{origin}: [sessions] must be a table of tables")
            sessions: dict[str, SessionConfig] = {}
            for sname, body in value.items():
                if not isinstance(body, Mapping):
                    raise ConfigError(f"{origin}: [sessions.{sname}] must be a table")
                unknown = set(body) - {"source_token"}
                if unknown:
                    raise ConfigError(
                        f"{origin}: [sessions.{sname}] unknown keys {sorted(unknown)}"
                    )
                token = body.get("source_token")
                if token is not None and not isinstance(token, str):
                    raise ConfigError(f"{origin}: sessions.{sname}.source_token must be a string")
                sessions[sname] = SessionConfig(sname, token)
            out["sessions"] = sessions
        elif name == "faces":
            if not isinstance(value, list):
                raise ConfigError(f"{origin}: faces must be an array of {{mesh=, fdp=}} tables")
            specs = []
            for i, item in enumerate(value):
                if not isinstance(item, Mapping) or "mesh" not in item or "fdp" not in item:
                    raise ConfigError(f"{origin}: faces[{i}] needs mesh = '...' and fdp = '...'")
                for part in ("mesh", "fdp", "id"):
                    if part in item and not isinstance(item[part], str):
                        raise ConfigError(
                            f"{origin}: faces[{i}].{part} must be a string, got "
                            f"{type(item[part]).__name__}"
                        )
                specs.append(
                    FaceSpec(
                        Path(str(item["mesh"])), Path(str(item["fdp"])), str(item.get("id", ""))
                    )
                )
            out["faces"] = tuple(specs)
        elif name in _SIMPLE:
            out[name] = _coerce(name, value, origin)
        else:
            raise ConfigError(f"{origin}: unknown setting {key!r}")
    return out


def _from_env(env: Mapping[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    sessions: dict[str, SessionConfig] = {}
    for key, value in env.items():
        if not key.startswith("FACECAST_"):
            continue
        name = key[len("FACECAST_") :].lower()
        if name == "faces":
            out["faces"] = _faces_from_env(value)
        elif name.startswith("session_") and name.endswith("_token"):
            sname = key[len("FACECAST_SESSION_") : -len("_TOKEN")]
            sessions[sname.lower()] = SessionConfig(sname.lower(), value)
        elif name in _SIMPLE:
            out[name] = _coerce(name, value, f"environment {key}")
        # Other FACECAST_* variables belong to other tools (FACECAST_SHARED, ...).
    if sessions:
        out["sessions"] = sessions
    return out


def _faces_from_env(value: str) -> tuple[FaceSpec, ...]:
    """``FACECAST_FACES``: ``MESH=FDP`` pairs separated by the path separator (``:``)."""
    specs = []
    for item in filter(None, value.split(os.pathsep)):
        mesh, sep, fdp = item.partition("=")
        if not sep or not mesh or not fdp:
            raise ConfigError(
                f"FACECAST_FACES entry {item!r}: expected MESH=FDP (pairs separated by "
                f"{os.pathsep!r})"
            )
        specs.append(FaceSpec(Path(mesh), Path(fdp)))
    return tuple(specs)


def load_config(
    path: Path | None = None,
    *,
    env: Mapping[str, str] | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> ServerConfig:
    """Build the configuration from a TOML file, the environment and CLI overrides.

    ``overrides`` holds already-typed values (``None`` means "not given"); ``faces`` given on
    the command line are appended to the file's faces, sessions are merged per name.
    """
    merged: dict[str, Any] = {}
    if path is not None:
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"cannot read config file {path}: {exc.strerror}") from None
        except UnicodeDecodeError as exc:
            raise ConfigError(
                f"{path}: not a UTF-8 text file (byte {exc.start}); --config takes a facecast.toml"
            ) from None
        try:
            table = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path}: not valid TOML: {exc}") from None
        merged.update(_from_table(table, str(path)))
    env_values = _from_env(env or {})
    sessions = dict(merged.get("sessions", {}))
    sessions.update(env_values.pop("sessions", {}))
    faces = tuple(merged.get("faces", ())) + tuple(env_values.pop("faces", ()))
    merged.update(env_values)
    for key, value in (overrides or {}).items():
        if value is None:
            continue
        if key == "faces":
            faces = faces + tuple(value)
        elif key == "sessions":
            sessions.update(value)
        elif key in _SIMPLE:
            merged[key] = value
        else:
            raise ConfigError(f"unknown setting {key!r}")
    merged["faces"] = faces
    merged["sessions"] = sessions
    try:
        return ServerConfig(**merged)
    except TypeError as exc:  # a wrongly typed value that slipped through
        raise ConfigError(f"invalid configuration: {exc}") from None
