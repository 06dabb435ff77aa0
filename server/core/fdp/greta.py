"""Old-Greta ``<head>_FDPs.txt`` files (the C++ Greta of 1999-2008): :func:`parse_greta`.

A ``#START`` / ``GROUP g n`` ... ``END`` header declares how many rows each group has, then
``#GROUP g`` sections hold ``x y z #vertex`` rows, row k of group g being FP g.k. ``#vertex`` is
0-based and ``#-1`` means "use the coordinates" (docs/ALGORITHM.md §10.5).
"""

from __future__ import annotations

import math
import re

from protocol.errors import TableError
from protocol.feature_points import FeaturePoint
from server.core.fdp.raw import MAX_MESH_VALUE, RawFdp, RawPoint
from server.errors import FdpError

# ASCII digits, bounded: ``\d+`` admits any Unicode digit and numbers int() refuses to convert.
_GROUP_LINE = re.compile(r"^GROUP\s+([0-9]{1,6})\s+([0-9]{1,6})\s*$")
_SECTION_LINE = re.compile(r"^#GROUP\s+([0-9]{1,6})\s*$")


def parse_greta(text: str, source: str) -> RawFdp:
    """Parse an old-Greta FDP text file (``#START`` ... ``END`` then ``#GROUP g`` sections).

    Rows are ``x y z #v`` (commas allowed). ``#v`` is a 0-based vertex and wins over the written
    coordinates, exactly as Greta's reader does: in ``greta_FDPs.txt`` the coordinates from
    group 8 on are shifted two rows against the refs, so only the refs are trustworthy. ``#-1``
    means "use the coordinates" (snapped to the nearest vertex later). Placeholders are skipped
    with a warning: ``#-1`` rows at (0, 0, 0), vertex 0 refs, and a vertex already used by an
    earlier row (Greta pads unknown points by repeating one vertex).
    The header may list fewer groups than Greta's 10 (``greta_FDPs.txt`` has 9).
    """
    src = source
    lines = text.splitlines()
    raw = RawFdp(source=src, format="greta")
    declared, first = _read_header(src, lines)
    seen_vertices: dict[int, str] = {}
    group: int | None = None
    row = 0
    for lineno in range(first, len(lines) + 1):
        line = lines[lineno - 1].strip()
        if not line:
            continue
        m = _SECTION_LINE.match(line)
        if m:
            group, row = int(m.group(1)), 0
            if group not in declared:
                raise FdpError(
                    f"{src}:{lineno}: section #GROUP {group} is not declared in the header"
                )
            continue
        if group is None:
            raise FdpError(f"{src}:{lineno}: data row before any '#GROUP g' line")
        row += 1
        if row > declared[group]:
            raise FdpError(
                f"{src}:{lineno}: group {group} has more rows than the {declared[group]} declared"
            )
        coords, ref = _parse_row(src, lineno, line)
        _add_point(raw, seen_vertices, f"{group}.{row}", lineno, coords, ref)
    for g, n in declared.items():
        if n and not any(p.fp.group == g for p in raw.points):
            raw.warnings.append(f"{src}: group {g}: no usable rows")
    return raw


def _read_header(src: str, lines: list[str]) -> tuple[dict[int, int], int]:
    """The declared row count of each group, and the 1-based line number after ``END``."""
    declared: dict[int, int] = {}
    i = 0
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i >= len(lines) or lines[i].strip() != "#START":
        raise FdpError(f"{src}:{i + 1}: expected '#START' (old-Greta FDP header)")
    i += 1
    while i < len(lines) and lines[i].strip() != "END":
        line = lines[i].strip()
        if line:
            m = _GROUP_LINE.match(line)
            if not m:
                raise FdpError(
                    f"{src}:{i + 1}: expected 'GROUP <g> <count>' or 'END', got {line!r}"
                )
            declared[int(m.group(1))] = int(m.group(2))
        i += 1
    if i >= len(lines):
        raise FdpError(f"{src}: missing 'END' after the GROUP header lines")
    return declared, i + 2


def _parse_row(src: str, lineno: int, line: str) -> tuple[tuple[float, float, float], int]:
    """``x y z #ref`` (commas allowed) -> ((x, y, z), ref)."""
    data, sep, ref_text = line.partition("#")
    if not sep:
        raise FdpError(f"{src}:{lineno}: expected 'x y z #vertex', got {line!r}")
    fields = data.replace(",", " ").split()
    try:
        values = [float(t) for t in fields]
        ref = int(ref_text.strip())
    except ValueError as exc:
        raise FdpError(f"{src}:{lineno}: expected 'x y z #vertex', got {line!r}") from exc
    if len(values) != 3:
        raise FdpError(f"{src}:{lineno}: expected 'x y z #vertex', got {line!r}")
    if not all(math.isfinite(c) and abs(c) <= MAX_MESH_VALUE for c in values):
        raise FdpError(
            f"{src}:{lineno}: coordinate out of range in {line!r}; give finite numbers within "
            f"±{MAX_MESH_VALUE:g} (the mesh's own units)"
        )
    return (values[0], values[1], values[2]), ref


def _add_point(
    raw: RawFdp,
    seen_vertices: dict[int, str],
    label: str,
    lineno: int,
    coords: tuple[float, float, float],
    ref: int,
) -> None:
    """Row ``label`` (``"g.k"``) as a point of ``raw``, or a warning when it is a placeholder."""
    src = raw.source
    try:
        fpt = FeaturePoint.parse(label)
    except TableError as exc:
        group, row = label.split(".")
        raise FdpError(f"{src}:{lineno}: row {row} of group {group}: {exc}") from exc
    item = f"line {lineno} (FP {label})"
    if ref == -1:
        if coords == (0.0, 0.0, 0.0):
            raw.warnings.append(f"{src}: {item}: placeholder (0, 0, 0) skipped")
            return
        raw.points.append(RawPoint(fp=fpt, position=coords, item=item))
        return
    if ref < -1:
        raise FdpError(f"{src}:{lineno}: vertex ref #{ref} is negative (use #-1 or 0..V-1)")
    if ref == 0:
        raw.warnings.append(f"{src}: {item}: placeholder vertex #0 skipped")
        return
    if ref in seen_vertices:
        raw.warnings.append(
            f"{src}: {item}: vertex #{ref} already used by FP {seen_vertices[ref]}; "
            "placeholder skipped"
        )
        return
    seen_vertices[ref] = label
    raw.points.append(RawPoint(fp=fpt, vertex=ref, item=item))
