"""Guards for the client commands' output paths.

A command that reads a file and writes another must never write over what it reads: the write
would destroy the input (``facecast track mediapipe take.npz --out take.npz``), or, for a
streaming reader, corrupt the very data being read.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from client.errors import ClientError

STDIO = "-"
"""The path that means stdin / stdout: never a file on disk."""

PathLike = str | os.PathLike[str]


def same_file(a: PathLike, b: PathLike) -> bool:
    """True when ``a`` and ``b`` name one file (through links, ``..`` or a relative path).

    ``os.path.samefile`` (device and inode) when both exist, so hard links and symlinks count;
    otherwise the resolved paths are compared, since a path that does not exist yet can only be
    "the same" as another by spelling.
    """
    try:
        return os.path.samefile(a, b)
    except OSError:
        pass
    try:
        return Path(a).resolve() == Path(b).resolve()
    except (OSError, RuntimeError):  # a symlink loop
        return os.path.abspath(a) == os.path.abspath(b)


def refuse_overwriting_inputs(
    output: PathLike | None, inputs: Mapping[str, PathLike | None], option: str = ""
) -> None:
    """Raise when ``output`` is one of ``inputs`` (role -> path; ``None`` / ``-`` are skipped).

    Args:
        output: the path about to be written (None or ``-``: nothing to check).
        inputs: what the command reads, by role ("the input file", "the --map file", ...).
        option: the output's option name (``--json``), for the message.

    Raises:
        ClientError: ``"<out>: is the input file; choose another output"``.
    """
    if output is None or os.fspath(output) == STDIO:
        return
    for role, path in inputs.items():
        if path is None or os.fspath(path) == STDIO:
            continue
        if same_file(output, path):
            where = f"{option} {os.fspath(output)}" if option else os.fspath(output)
            spelled = "" if os.fspath(output) == os.fspath(path) else f" ({os.fspath(path)})"
            raise ClientError(f"{where}: is {role}{spelled}; choose another output")
