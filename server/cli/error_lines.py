"""The one line an OSError becomes at the CLI boundary: the option that named the file, the
file, what is wrong and what to do (``--fdp x.json: no such file; did you mean y.json?``).

Every command opens files the user typed, through many libraries; rather than each command
catching its own, :func:`server.cli.main.main` turns whatever OSError reaches it into this line.
The option is found by looking for the file name among the parsed arguments.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Iterator
from pathlib import PurePath

from protocol.files import os_error_reason


def _chosen_actions(
    parser: argparse.ArgumentParser, args: argparse.Namespace
) -> Iterator[argparse.Action]:
    """The arguments of the (sub)command that ``args`` came from, outermost first."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            # ``fap info`` stores its full name in ``command``: its first word is the choice.
            given = str(getattr(args, action.dest, None) or "").split(" ")[0]
            chosen = action.choices.get(given)
            if isinstance(chosen, argparse.ArgumentParser):
                yield from _chosen_actions(chosen, args)
        else:
            yield action


def _names(value: object) -> list[str]:
    if isinstance(value, str | PurePath):
        return [os.fspath(value)]
    if isinstance(value, list | tuple):
        return [os.fspath(v) for v in value if isinstance(v, str | PurePath)]
    return []


def option_for(parser: argparse.ArgumentParser, args: argparse.Namespace, filename: str) -> str:
    """The option that gave ``filename`` (``"--mesh"``), or ``""`` for a positional argument
    (its place says which it is), a file given to several arguments, or a file no argument
    names (one the command found)."""
    holders = [
        action
        for action in _chosen_actions(parser, args)
        if filename in _names(getattr(args, action.dest, None))
    ]
    if len(holders) != 1 or not holders[0].option_strings:
        return ""  # a positional, or given twice: naming one option could blame the wrong one
    return str(max(holders[0].option_strings, key=len))


def os_error_line(exc: OSError, parser: argparse.ArgumentParser, args: argparse.Namespace) -> str:
    """``"--mesh face.obj: no such mesh file; did you mean face2.obj?"``: ``exc`` in words.

    An error naming no file (a socket's, say) keeps its own text without the ``[Errno N]``.
    """
    if exc.filename is None:
        return os_error_reason(exc)
    filename = os.fsdecode(exc.filename)
    option = option_for(parser, args, filename)
    where = f"{option} {filename}" if option else filename
    return f"{where}: {os_error_reason(exc)}"


def with_option(message: str, parser: argparse.ArgumentParser, args: argparse.Namespace) -> str:
    """``message`` (``"t.json: no such FDP file"``) led by the option that named its file
    (``"--target t.json: ..."``) when a library said which file but could not know the option."""
    head, sep, _ = message.partition(": ")
    if not sep or head.startswith("-"):
        return message
    option = option_for(parser, args, head)
    return f"{option} {message}" if option else message
