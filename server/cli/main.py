"""The ``facecast`` console script: subcommands registered by the modules that own them.

This is the composition root, so it is the one place allowed to see both ``server`` and
``client``. Each command module exposes ``register(subparsers)`` and sets ``func`` on its parsers;
heavy imports (numba, scipy, FastAPI) happen inside the handlers so that ``facecast fap info``
starts in milliseconds.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Callable, Sequence
from typing import Any

# Owned by: client (files, tracking, clients) and server (faces, weights, serving, benchmarks).
COMMAND_MODULES: tuple[str, ...] = (
    "client.cli.fap",  # fap info, fap convert
    "client.cli.track",  # track
    "client.cli.takes",  # takes list, takes fetch
    "client.cli.calibrate",  # calibrate
    "client.cli.clients",  # replay, view, loadtest
    "server.cli.fdp",  # fdp check, fdp import
    "server.cli.weights",  # weights, morph
    "server.cli.serve",  # serve
    "server.cli.bench",  # bench ...
)

# Commands whose actions are subparsers that do not name themselves in ``command`` (as
# ``fap info`` does with ``set_defaults(command=...)``): the attribute holding the action.
ACTION_DESTS: dict[str, str] = {"fdp": "fdp_command", "bench": "bench", "takes": "takes_command"}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="facecast",
        description="MPEG-4 facial animation server: deform faces from FAP streams.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def command_label(args: argparse.Namespace) -> str:
    """The command as typed, for error lines: ``fdp check``, ``bench codec``, ``weights``."""
    label = str(args.command)
    action = getattr(args, ACTION_DESTS.get(label, ""), None)
    return f"{label} {action}" if isinstance(action, str) and action else label


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    func: Callable[[argparse.Namespace], Any] | None = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        result = func(args)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # stdout was closed early (e.g. piped into `head`): not an error of ours.
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except Exception as exc:  # the user-facing boundary: our errors become one clear line
        from protocol.errors import ProtocolError
        from server.errors import ServerError

        client_error: type[BaseException] = ProtocolError
        try:
            from client.errors import ClientError

            client_error = ClientError
        except ImportError:
            pass
        if isinstance(exc, OSError):
            from server.cli.error_lines import os_error_line

            print(
                f"facecast {command_label(args)}: error: {os_error_line(exc, parser, args)}",
                file=sys.stderr,
            )
            return 1
        if isinstance(exc, ProtocolError | ServerError | client_error):
            from server.cli.error_lines import with_option

            line = with_option(str(exc), parser, args)
            print(f"facecast {command_label(args)}: error: {line}", file=sys.stderr)
            return 1
        raise
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
