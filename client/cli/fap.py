"""``facecast fap info FILE [--json]`` and ``facecast fap convert IN OUT [--strict]``.

``info`` summarises a ``.fap`` file (frames, fps, duration, version, name, the FAPs it moves
with their ranges, and the quirks the reader repaired, each with ``file:line``). ``convert``
rewrites any readable file in the standard form (:func:`protocol.fapfile.writer.write_fap`) and
reports the quirks it repaired on stderr.

Unreadable input raises :class:`protocol.errors.FapFileError`; the composition root
(``server/cli/main.py``) prints it as ``facecast fap info: error: FILE:LINE: ...`` and exits 1.
Each subcommand sets ``command`` to its full name so that prefix names the subcommand.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import sys
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from numpy.typing import NDArray

from protocol.fapfile.options import add_reader_flags
from protocol.fapfile.quirks import FapWarning
from protocol.fapfile.reader import FapReader, check_fap_content, read_fap
from protocol.fapfile.writer import FapWriter
from protocol.faps import EXPRESSIONS, FAPS, NUM_FAPS, VISEMES
from protocol.files import SNIFF_BYTES
from protocol.frame import FapFrame

STDIO = "-"


def register(subparsers: Any) -> None:
    """Add the ``fap`` command (``info`` and ``convert``) to the top-level subparsers."""
    fap = subparsers.add_parser(
        "fap",
        help="inspect and normalise MPEG-4 .fap files",
        description="Inspect and normalise ASCII MPEG-4 .fap files (Xface, Greta, VREng).",
    )
    fap.set_defaults(func=lambda _args: _print_help(fap))
    sub = fap.add_subparsers(dest="fap_command", metavar="SUBCOMMAND")

    info = sub.add_parser(
        "info",
        help="summarise a .fap file and the quirks it has",
        description="Print frames, fps, duration, version, name, the FAPs that move "
        "(name, min, max) and every repaired quirk with FILE:LINE.",
    )
    info.add_argument("file", metavar="FILE", help="the .fap file ('-' for stdin)")
    info.add_argument("--json", action="store_true", help="print one JSON object")
    add_reader_flags(info)
    info.set_defaults(func=info_command, command="fap info")

    convert = sub.add_parser(
        "convert",
        help="rewrite a .fap file in the standard form",
        description="Normalise any readable .fap file to the standard form: header "
        "'2.1 name fps nframes', 68-token masks, FAP 1/2 as 4/6 integers, integer values, "
        "frames numbered from 0, LF line endings. Repaired quirks are reported on stderr.",
    )
    convert.add_argument("input", metavar="IN", help="the .fap file to read ('-' for stdin)")
    convert.add_argument("output", metavar="OUT", help="the file to write ('-' for stdout)")
    convert.add_argument("--name", help="header name to write (default: the input's)")
    add_reader_flags(convert)
    convert.set_defaults(func=convert_command, command="fap convert")


def _print_help(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return 2


@contextlib.contextmanager
def _open_input(path: str) -> Iterator[TextIO]:
    # newline="" keeps CRLF visible to the reader, which reports it.
    if path == STDIO:
        stream = io.TextIOWrapper(sys.stdin.buffer, encoding="utf-8", errors="replace", newline="")
        try:
            yield stream
        finally:
            stream.detach()
    else:
        with open(path, "rb") as raw:
            check_fap_content(raw.read(SNIFF_BYTES), path)
        with open(path, encoding="utf-8", errors="replace", newline="") as stream:
            yield stream


def _source(path: str) -> str:
    return "<stdin>" if path == STDIO else path


@dataclass(slots=True)
class _Summary:
    """Running per-FAP statistics over a stream of frames (constant memory)."""

    frames: int = 0
    minimum: NDArray[np.float64] = field(default_factory=lambda: np.full(NUM_FAPS, np.inf))
    maximum: NDArray[np.float64] = field(default_factory=lambda: np.full(NUM_FAPS, -np.inf))
    masked: NDArray[np.int64] = field(default_factory=lambda: np.zeros(NUM_FAPS, np.int64))
    visemes: set[int] = field(default_factory=set)
    expressions: set[int] = field(default_factory=set)

    def add(self, reader: FapReader) -> None:
        for frame in reader:
            self.frames += 1
            mask = frame.mask
            values = frame.values.astype(np.float64)
            self.masked += mask
            self.minimum[mask] = np.minimum(self.minimum[mask], values[mask])
            self.maximum[mask] = np.maximum(self.maximum[mask], values[mask])
            if frame.viseme is not None:
                self.visemes.update((frame.viseme.select1, frame.viseme.select2))
            if frame.expression is not None:
                self.expressions.update((frame.expression.select1, frame.expression.select2))


def _number(value: float) -> int | float:
    return int(value) if float(value).is_integer() else float(value)


def _warning_dict(warning: FapWarning, counts: dict[str, int]) -> dict[str, Any]:
    return {
        "source": warning.source,
        "line": warning.line,
        "code": warning.code,
        "message": warning.message,
        "count": counts.get(warning.code, 1),
    }


def _format_warning(warning: FapWarning, counts: dict[str, int]) -> str:
    count = counts.get(warning.code, 1)
    more = f" ({count} occurrences; first shown)" if count > 1 else ""
    return f"{warning}{more}"


def info_command(args: argparse.Namespace) -> int:
    """``facecast fap info``: summarise one file; raises FapFileError when unreadable."""
    source = _source(args.file)
    with _open_input(args.file) as stream:
        reader = FapReader(stream, source, args.strict, vreng_v20=args.vreng_v20)
        header = reader.header
        summary = _Summary()
        summary.add(reader)
    faps = []
    for i in np.flatnonzero(summary.masked):
        if i < 2:
            continue
        faps.append(
            {
                "fap": int(i) + 1,
                "name": FAPS[i].name,
                "min": _number(summary.minimum[i]),
                "max": _number(summary.maximum[i]),
                "frames": int(summary.masked[i]),
            }
        )
    result: dict[str, Any] = {
        "file": source,
        "frames": summary.frames,
        "fps": _number(header.fps),
        "duration": summary.frames / header.fps,
        "version": header.version,
        "name": header.name,
        "declared_frames": header.declared_frames,
        "faps": faps,
        "viseme_frames": int(summary.masked[0]),
        "visemes": sorted(summary.visemes),
        "expression_frames": int(summary.masked[1]),
        "expressions": sorted(summary.expressions),
        "warnings": [_warning_dict(w, reader.counts) for w in reader.warnings],
    }
    if args.json:
        print(json.dumps(result, indent=None, sort_keys=False))
        return 0
    _print_info(result, reader)
    return 0


def _print_info(result: dict[str, Any], reader: FapReader) -> None:
    declared = result["declared_frames"]
    claim = "" if declared in (None, result["frames"]) else f" (the header declares {declared})"
    print(f"file:      {result['file']}")
    print(f"version:   {result['version'] or '(none)'}")
    print(f"name:      {result['name'] or '(none)'}")
    print(f"frames:    {result['frames']}{claim}")
    print(f"fps:       {result['fps']}")
    print(f"duration:  {result['duration']:.3f} s")
    if result["viseme_frames"]:
        names = ", ".join(f"{v} {VISEMES[v].name}" for v in result["visemes"])
        print(f"visemes:   FAP 1 in {result['viseme_frames']} frame(s): {names}")
    if result["expression_frames"]:
        names = ", ".join(f"{e} {EXPRESSIONS[e]}" for e in result["expressions"])
        print(f"expressions: FAP 2 in {result['expression_frames']} frame(s): {names}")
    faps: list[dict[str, Any]] = result["faps"]
    moving = sum(1 for f in faps if f["min"] != 0 or f["max"] != 0)
    print(f"FAPs:      {len(faps)} low-level FAP(s) masked, {moving} with non-zero values")
    if faps:
        print(f"  {'FAP':>4}  {'name':<22} {'min':>10} {'max':>10} {'frames':>7}")
        for f in faps:
            print(
                f"  {f['fap']:>4}  {f['name']:<22} {f['min']:>10} {f['max']:>10} {f['frames']:>7}"
            )
    if reader.warnings:
        print(f"warnings:  {len(reader.warnings)} kind(s) of quirk repaired")
        for warning in reader.warnings:
            print(f"  {_format_warning(warning, reader.counts)}")
    else:
        print("warnings:  none (standard form)")


def convert_command(args: argparse.Namespace) -> int:
    """``facecast fap convert``: write IN in the standard form to OUT (never IN itself)."""
    from client.cli.outputs import refuse_overwriting_inputs

    # Converting in place would replace the original (quirks, VREng scale, its exact text)
    # with no way back; the user must pick another name and rename on purpose.
    refuse_overwriting_inputs(args.output, {"the input file": args.input})
    source = _source(args.input)
    # The header needs the exact frame count before the first frame. A file is read twice
    # (count, then write) so memory stays constant; stdin can be read only once, so its
    # frames are held in memory.
    frames: Iterable[FapFrame]
    if args.input == STDIO:
        with _open_input(STDIO) as stream:
            fap_file = read_fap(stream.read(), source, args.strict, vreng_v20=args.vreng_v20)
        header, warnings, counts = fap_file.header, fap_file.warnings, fap_file.counts
        frames, count = fap_file.frames, len(fap_file.frames)
    else:
        with _open_input(args.input) as stream:
            reader = FapReader(stream, source, args.strict, vreng_v20=args.vreng_v20)
            header = reader.header
            count = sum(1 for _ in reader)
        warnings, counts = reader.warnings, reader.counts
        frames = _reread(args, source)
    if args.output == STDIO:
        name = args.name or header.name or "facecast"
        with FapWriter(sys.stdout, header.fps, name, nframes=count) as writer:
            for frame in frames:
                writer.write(frame)
    else:
        _write_file(Path(args.output), frames, header.fps, args.name or header.name, count)
    for warning in warnings:
        print(f"repaired: {_format_warning(warning, counts)}", file=sys.stderr)
    if args.output != STDIO:
        print(f"wrote {args.output}: {count} frame(s) at {_number(header.fps)} fps")
    return 0


def _reread(args: argparse.Namespace, source: str) -> Iterator[FapFrame]:
    with _open_input(args.input) as stream:
        yield from FapReader(stream, source, args.strict, vreng_v20=args.vreng_v20)


def _write_file(out: Path, frames: Iterable[FapFrame], fps: float, name: str, count: int) -> None:
    # Write beside the target and rename at the end, so a failure half-way leaves no
    # truncated output.
    fd, tmp_name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    try:
        # mkstemp makes the file private (0600); give the result ordinary permissions.
        os.chmod(tmp_name, out.stat().st_mode & 0o777 if out.exists() else 0o644)
        with (
            os.fdopen(fd, "w", encoding="utf-8", newline="\n") as tmp,
            FapWriter(tmp, fps, name or out.stem, nframes=count) as writer,
        ):
            for frame in frames:
                writer.write(frame)
        os.replace(tmp_name, out)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp_name)
        raise
