"""``facecast serve``: run the server (demo face and ``demo`` session by default).

Settings come from ``--config facecast.toml``, then ``FACECAST_*`` environment variables, then
the command line (each later source wins). The viewer URL is printed on stdout once the server
listens (with the real port when ``--port 0``).

With ``--redis redis://HOST:PORT/DB`` (``FACECAST_REDIS``) the server is one node of several:
sources and viewers may connect to any node, frames travel between nodes through Redis, and
``/api/sessions`` lists the sessions of every node (see ``server.hub.backend``). ``--node-id``
(``FACECAST_NODE_ID``) names the node; the default is the host name and process id.

HTTPS (which browsers want before they allow the camera anywhere but on localhost):
``--tls-cert FILE --tls-key FILE``, or ``--tls-self-signed`` for a LAN (a certificate for this
machine's names and addresses, made once and kept; friends accept the browser's warning once).
With ``--host 0.0.0.0`` (or ``::``) the URLs at this machine's LAN addresses are printed too.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import asyncio
    from collections.abc import Callable


def register(subparsers: Any) -> None:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "serve",
        help="serve faces and sessions over HTTP and WebSocket",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", type=Path, help="facecast.toml with server settings")
    p.add_argument("--host", help="listen address (default 127.0.0.1)")
    p.add_argument("--port", type=int, help="listen port (default 8765; 0 picks a free one)")
    p.add_argument(
        "--mesh", type=Path, action="append", default=[], help="a face mesh (repeatable)"
    )
    p.add_argument(
        "--fdp",
        type=Path,
        action="append",
        default=[],
        help="the FDP file of the --mesh at the same position (repeatable)",
    )
    p.add_argument(
        "--no-demo",
        dest="demo",
        action="store_const",
        const=False,
        help="do not load the demo face nor run the demo session",
    )
    p.add_argument(
        "--record",
        type=Path,
        dest="record_dir",
        metavar="DIR",
        help="append every accepted source frame to DIR/<session>-<time>.fap",
    )
    p.add_argument("--cache-dir", type=Path, help="weights cache and uploaded faces")
    p.add_argument("--web-dir", type=Path, help="the web page folder (default client/web)")
    p.add_argument("--source-token", help="source token for sessions without their own")
    p.add_argument("--viewer-token", help="require this token from viewers")
    p.add_argument("--admin-token", help="token for uploads and issuing session tokens")
    p.add_argument("--weights-mode", choices=("faithful", "robust", "continuous"))
    p.add_argument(
        "--semantics",
        metavar="NAME|FILE",
        help="FAP semantics: calibrated (default), standard (Xface/Greta conformance), or a "
        "facecast-semantics/1 file (facecast calibrate)",
    )
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"))
    p.add_argument(
        "--event-loop",
        choices=("auto", "asyncio", "uvloop"),
        help="asyncio event loop implementation (default auto: uvloop when installed)",
    )
    p.add_argument(
        "--redis",
        metavar="URL",
        help="redis://HOST:PORT/DB: run as one node of several sharing sessions (FACECAST_REDIS)",
    )
    p.add_argument("--node-id", help="this node's name (FACECAST_NODE_ID; default host-pid)")
    p.add_argument("--tls-cert", type=Path, metavar="FILE", help="PEM certificate: serve HTTPS")
    p.add_argument("--tls-key", type=Path, metavar="FILE", help="the certificate's PEM key")
    p.add_argument(
        "--tls-self-signed",
        action="store_const",
        const=True,
        help="serve HTTPS with a certificate made for this machine (kept in FACECAST_TLS_DIR, "
        "default ~/.local/share/facecast/tls): friends' browsers warn once, then the camera "
        "works",
    )
    p.set_defaults(func=serve)


def build_config(args: argparse.Namespace, env: dict[str, str] | None = None) -> Any:
    from server.config import FaceSpec, load_config
    from server.errors import ConfigError

    if len(args.mesh) != len(args.fdp):
        raise ConfigError(
            f"--mesh given {len(args.mesh)} times but --fdp {len(args.fdp)} times: "
            "pass one --fdp per --mesh, in the same order"
        )
    from protocol.files import missing_file

    for option, path in [*(("--mesh", m) for m in args.mesh), *(("--fdp", f) for f in args.fdp)]:
        if not path.is_file():
            raise ConfigError(f"{option} {path}: {missing_file(path)}")
    config_path = args.config
    if config_path is None and Path("facecast.toml").is_file():
        config_path = Path("facecast.toml")
    overrides = {
        name: getattr(args, name)
        for name in (
            "host",
            "port",
            "demo",
            "record_dir",
            "cache_dir",
            "web_dir",
            "source_token",
            "viewer_token",
            "admin_token",
            "weights_mode",
            "semantics",
            "log_level",
            "event_loop",
            "redis",
            "node_id",
            "tls_cert",
            "tls_key",
            "tls_self_signed",
        )
    }
    overrides["faces"] = [FaceSpec(m, f) for m, f in zip(args.mesh, args.fdp, strict=True)]
    return load_config(config_path, env=os.environ if env is None else env, overrides=overrides)


def loop_factory(choice: str) -> Callable[[], asyncio.AbstractEventLoop] | None:
    """The event loop factory for ``event_loop`` = auto / asyncio / uvloop (None: standard)."""
    from server.errors import ConfigError

    if choice == "asyncio":
        return None
    try:
        import uvloop
    except ImportError:
        if choice == "uvloop":
            raise ConfigError(
                "event_loop = uvloop, but uvloop is not installed: pip install uvloop, "
                "or set event_loop = auto / asyncio"
            ) from None
        return None
    return uvloop.new_event_loop


def check_web_dir(web_dir: Path | None) -> None:
    """A ``web_dir`` given explicitly must hold the page: refuse it now, not 404 later."""
    from server.errors import ConfigError

    if web_dir is not None and not (web_dir / "index.html").is_file():
        what = "is not a directory" if not web_dir.is_dir() else "has no index.html"
        raise ConfigError(
            f"web_dir {web_dir} {what}: point it at the folder with the viewer page "
            "(index.html, src/), e.g. client/web"
        )


def serve(args: argparse.Namespace) -> int:
    import asyncio
    import logging

    from uvicorn.config import STARTUP_FAILURE

    from server.web.app import create_app
    from server.web.serve import FacecastServer, bind_socket, uvicorn_config
    from server.web.tls import tls_for
    from server.web.urls import lan_addresses, startup_lines

    config = build_config(args)
    check_web_dir(config.web_dir)
    if config.cache_dir is None:
        # Weights are worth keeping between runs; a per-user cache by default.
        from dataclasses import replace

        base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
        config = replace(config, cache_dir=base / "facecast")
    logging.getLogger().setLevel(config.log_level.upper())
    addresses = lan_addresses()
    tls = tls_for(config, addresses, os.environ)
    app = create_app(config)

    def started(port: int) -> None:
        # The first line is the contract scripts and tests read: the viewer URL.
        for line in startup_lines(config, port, addresses):
            print(line, flush=True)
        for line in tls.notes if tls is not None else ():
            print(line, flush=True)

    server = FacecastServer(uvicorn_config(app, config, tls), app, on_started=started)
    sock = bind_socket(config)
    try:
        with asyncio.Runner(loop_factory=loop_factory(config.event_loop)) as runner:
            runner.run(server.serve(sockets=[sock]))
    except KeyboardInterrupt:
        # uvicorn re-raises the SIGINT it handled once its graceful shutdown is done.
        pass
    except SystemExit as exc:
        # uvicorn's own start-up failure (it has logged why): reported below, status 1
        if exc.code != STARTUP_FAILURE:
            raise
    finally:
        sock.close()
    if not server.started:
        print("facecast serve: the server did not start (see the log above)", file=sys.stderr)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m server.cli.serve``: the serve command alone (used by the integration tests)."""
    import logging

    parser = argparse.ArgumentParser(prog="facecast")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["serve", *(sys.argv[1:] if argv is None else argv)])
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    from server.errors import ServerError

    try:
        return serve(args)
    except (ServerError, OSError) as exc:
        print(f"facecast serve: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
