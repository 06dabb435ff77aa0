"""Checks on the files a server-side command writes, made before any work is done.

A command that reads a file and writes another must never write over what it reads: ``fdp
import --out x_FDPs.txt x_FDPs.txt`` would otherwise replace the only copy of the input with
the converted JSON. The checks run before the (possibly long) computation, so a typo costs
nothing.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from server.errors import ServerError


def check_output(
    option: str,
    out: str | os.PathLike[str],
    inputs: Iterable[tuple[str, str | os.PathLike[str] | None]],
    error: type[ServerError] = ServerError,
) -> Path:
    """``out`` as a :class:`Path`, once it is known to be writable (its folder exists and
    takes files), not a directory and not one of ``inputs``.

    ``option`` names the argument in messages (``"--out"``); ``inputs`` are (role, path) pairs,
    e.g. ``("the mesh", "face.obj")``; a ``None`` path (an input not given, or built in) is
    skipped. Raises ``error`` naming the output, the input it would overwrite and the fix.
    """
    path = Path(out)
    if path.is_dir():
        raise error(f"{option} {path} is a directory; give a file name to write")
    folder = path.parent
    if not folder.is_dir():
        raise error(f"{option} {path}: the folder {folder} does not exist; create it first")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise error(f"{option} {path}: cannot write in the folder {folder}")
    if not path.exists():
        return path  # a new file cannot be any input
    for role, given in inputs:
        if given is None or not Path(given).exists():
            continue
        try:
            same = os.path.samefile(path, given)
        except OSError:
            continue  # unreadable or racing input: the read itself will report it
        if same:
            raise error(f"{option} {path} is an input file ({role} {given}); choose another output")
    return path
