"""How many vertices a mesh will have, known before it is parsed or flattened.

A face of millions of vertices cannot be animated at 30 fps here, and parsing one is where
memory goes: a 64 MiB OBJ of 8.4 M vertices, or a 0.9 MB glTF whose node instancing flattens to
9.36 M vertices (its child process peaked at 9 GB). So the count is read from what the file
declares, cheaply, and a mesh over :data:`MAX_FACE_VERTICES` is refused before any of that:

* OBJ: its ``v`` lines, counted in the raw bytes;
* PLY: the header's ``element vertex N``; OFF: the counts line;
* STL: binary, 3 per triangle of the header's count (ASCII: its ``vertex`` lines);
* glTF/GLB: loaded unflattened (each geometry once), then every instance in the scene graph
  is counted before it is flattened (:func:`flattened_vertices`).
"""

from __future__ import annotations

import re
import struct
from pathlib import Path
from typing import Any

from server.errors import MeshError

MAX_FACE_VERTICES = 2_000_000
"""Vertices a face may have (after flattening its scene): bench deform measures 1 M vertices
at ~25 ms a frame on this kind of machine, so twice that is already past 30 fps."""

_PLY_VERTEX = re.compile(rb"^element\s+vertex\s+(\d+)\s*$", re.MULTILINE)


def declared_vertices(path: Path) -> int | None:
    """The vertex count ``path`` declares (see the module doc); None when the format does not
    say it up front (glTF, counted after loading) or the file is too damaged to tell."""
    suffix = path.suffix.lower()
    if suffix == ".obj":
        data = path.read_bytes()
        return data.count(b"\nv ") + data.count(b"\nv\t") + int(data.startswith((b"v ", b"v\t")))
    if suffix == ".ply":
        with path.open("rb") as fh:
            head = fh.read(4096)
        match = _PLY_VERTEX.search(head.split(b"end_header", 1)[0])
        return int(match.group(1)) if match else None
    if suffix == ".off":
        return _off_vertices(path)
    if suffix == ".stl":
        return _stl_vertices(path)
    return None


def _off_vertices(path: Path) -> int | None:
    with path.open("rb") as fh:
        lines = [ln.strip() for ln in fh.read(4096).splitlines()]
    words = [ln for ln in lines if ln and not ln.startswith(b"#")]
    if not words:
        return None
    first = words[0].split()
    counts = first[1:] if first[0].endswith(b"OFF") else first
    if not counts and len(words) > 1:
        counts = words[1].split()
    return int(counts[0]) if counts and counts[0].isdigit() else None


def _stl_vertices(path: Path) -> int | None:
    size = path.stat().st_size
    with path.open("rb") as fh:
        head = fh.read(84)
    if len(head) == 84:
        (triangles,) = struct.unpack("<I", head[80:84])
        if 84 + 50 * triangles == size:
            return 3 * int(triangles)
    return path.read_bytes().count(b"vertex")


def flattened_vertices(scene: Any) -> int:
    """Vertices a trimesh scene will have once every geometry instance is flattened."""
    total = 0
    for node in scene.graph.nodes_geometry:
        _, name = scene.graph[node]
        vertices = getattr(scene.geometry.get(name), "vertices", None)
        total += 0 if vertices is None else len(vertices)
    return total


def check_vertices(src: str, count: int | None, limit: int, what: str = "") -> None:
    """Raise :class:`MeshError` naming ``src`` when ``count`` is over ``limit``."""
    if count is not None and count > limit:
        raise MeshError(
            f"{src}: {count:,} vertices{what} is more than a face may have ({limit:,}); "
            "decimate the mesh (or split off what is not the head)"
        )
