"""The reader options of every command that reads ``.fap`` files, under one set of names.

``fap info`` names ``--vreng-v20`` in its quirk report (:mod:`protocol.fapfile.header`), so
``fap convert``, ``replay`` and ``bench codec`` must take it too; they add these flags from
here (argparse ``store_true`` options whose ``dest`` is the reader's keyword) rather than each
spelling its own.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Final


@dataclass(frozen=True, slots=True)
class ReaderFlag:
    """One boolean reader option: the command-line flag, the reader keyword, the help text."""

    flag: str
    keyword: str
    help: str


READER_FLAGS: Final = (
    ReaderFlag(
        "--strict", "strict", "refuse any deviation from the standard form instead of repairing it"
    ),
    ReaderFlag(
        "--vreng-v20",
        "vreng_v20",
        "read version-2.0 files as VREng does (values divided by 20)",
    ),
)


def add_reader_flags(parser: Any) -> None:
    """Add :data:`READER_FLAGS` to an ``argparse`` parser (or argument group)."""
    for option in READER_FLAGS:
        parser.add_argument(option.flag, dest=option.keyword, action="store_true", help=option.help)


def reader_options(args: Any) -> dict[str, bool]:
    """The reader keywords (``strict``, ``vreng_v20``) as parsed into ``args``."""
    return {option.keyword: bool(getattr(args, option.keyword, False)) for option in READER_FLAGS}
