"""Face meshes: loading (OBJ, PLY, GLB/glTF, STL) and the topology queries the FDP tools need.

Vertex order is sacred here: FDP files name vertices by index, so a mesh is always loaded with
trimesh's ``process=False, maintain_order=True``. Without those flags trimesh merges duplicate
vertices and drops unreferenced ones, which silently shifts every index (the Greta head keeps
eight unused bounding-box corners at indices 0-7 for exactly that reason).

Units are whatever the file uses ("mesh units"); axes are the MPEG-4 face axes
(+x the face's own left, +y up, +z out of the face).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.files import binary_kind, missing_file, os_error_reason, read_head, wrong_content
from server.core.mesh_budget import (
    MAX_FACE_VERTICES,
    check_vertices,
    declared_vertices,
    flattened_vertices,
)
from server.core.texture import (
    Texture,
    material_texture,
    obj_corner_uvs,
    obj_file_texture,
    obj_original_texture,
    write_material,
)
from server.errors import MeshError

log = logging.getLogger(__name__)

#: File extensions :func:`load_mesh` accepts (trimesh does the parsing).
MESH_SUFFIXES: tuple[str, ...] = (".obj", ".ply", ".glb", ".gltf", ".stl", ".off")


@dataclass
class Mesh:
    """A triangle mesh with a fixed vertex order.

    ``vertices``: (V, 3) float64, mesh units. ``faces``: (F, 3) int64, 0-based vertex indices.
    ``uvs``: (V, 2) float32 per-vertex texture coordinates, or None.
    ``submeshes``: vertex indices (int64) of each named part (one per geometry of a glTF scene).
    ``source``: where the mesh came from (a path, or a description), used in error messages.

    The arrays are validated and made C-contiguous on construction; a :class:`MeshError`
    names the first bad item (vertex or face index).
    """

    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    uvs: NDArray[np.float32] | None = None
    submeshes: dict[str, NDArray[np.int64]] = field(default_factory=dict)
    source: str = "<memory>"
    corner_uvs: NDArray[np.float32] | None = None
    """(F, 3, 2) float32 UVs per triangle corner (seams kept), or None."""
    texture: Texture | None = None
    """The material's base-colour image (:mod:`server.core.texture`), or None."""

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64)
        if self.uvs is not None:
            self.uvs = np.ascontiguousarray(self.uvs, dtype=np.float32)
        if self.corner_uvs is None and self.uvs is not None and self.texture is not None:
            self.corner_uvs = self.uvs[self.faces]
        if self.corner_uvs is not None:
            self.corner_uvs = np.ascontiguousarray(self.corner_uvs, dtype=np.float32)
        self.submeshes = {
            name: np.ascontiguousarray(idx, dtype=np.int64) for name, idx in self.submeshes.items()
        }
        _validate(self)

    # -- sizes ---------------------------------------------------------------------------------

    @property
    def vertex_count(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def face_count(self) -> int:
        return int(self.faces.shape[0])

    @property
    def bbox_diagonal(self) -> float:
        """Length of the axis-aligned bounding box diagonal of the *used* vertices, mesh units.

        Unreferenced vertices (the Greta head's bounding-box corners) are left out so that
        tolerances derived from this stay proportional to the face.
        """
        used = self.used_vertices()
        pts = self.vertices[used] if used.size else self.vertices
        return float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))

    def used_vertices(self) -> NDArray[np.int64]:
        """Sorted indices of the vertices referenced by at least one face, (U,) int64."""
        counts = np.bincount(self.faces.ravel(), minlength=self.vertex_count)
        return np.flatnonzero(counts).astype(np.int64)

    # -- topology ------------------------------------------------------------------------------

    def edges(self) -> NDArray[np.int64]:
        """All directed half-edges of the faces, (3F, 2) int64 (face order, then corner order)."""
        f = self.faces
        return np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]).astype(np.int64)

    def _edge_keys(self) -> NDArray[np.int64]:
        """(3F,) each half-edge as one int64, ``low × V + high``: sorting and counting one
        column is several times faster than rows (``np.unique(axis=0)``), in the same order."""
        e = np.sort(self.edges(), axis=1)
        keys: NDArray[np.int64] = e[:, 0] * np.int64(self.vertex_count) + e[:, 1]
        return keys

    def _edges_of(self, keys: NDArray[np.int64]) -> NDArray[np.int64]:
        n = np.int64(self.vertex_count)
        return np.stack([keys // n, keys % n], axis=1).astype(np.int64)

    def edges_unique(self) -> NDArray[np.int64]:
        """Undirected edges, each once with the smaller index first, (E, 2) int64, sorted."""
        return self._edges_of(np.unique(self._edge_keys()))

    def boundary_edges(self) -> NDArray[np.int64]:
        """Undirected edges used by exactly one face, (B, 2) int64."""
        uniq, counts = np.unique(self._edge_keys(), return_counts=True)
        return self._edges_of(uniq[counts == 1])

    def boundary_loops(self) -> list[NDArray[np.int64]]:
        """Closed boundary loops as ordered vertex index arrays, longest first.

        Boundary vertices shared by two loops (non-manifold "bow ties") are walked once per
        loop; this is enough for counting the openings of a face (neck, mouth, eyes).
        """
        edges = self.boundary_edges()
        neighbours: dict[int, list[int]] = {}
        for a, b in edges.tolist():
            neighbours.setdefault(a, []).append(b)
            neighbours.setdefault(b, []).append(a)
        unused = {(min(a, b), max(a, b)) for a, b in edges.tolist()}
        loops: list[NDArray[np.int64]] = []
        while unused:
            a, b = unused.pop()
            loop = [a, b]
            prev, cur = a, b
            while cur != a:
                nxt = None
                for n in neighbours[cur]:
                    key = (min(cur, n), max(cur, n))
                    if n != prev and key in unused:
                        nxt = n
                        unused.discard(key)
                        break
                if nxt is None:
                    break  # an open chain (non-manifold); keep what was walked
                prev, cur = cur, nxt
                if cur != a:
                    loop.append(cur)
            loops.append(np.asarray(loop, dtype=np.int64))
        loops.sort(key=len, reverse=True)
        return loops

    def component_labels(self) -> NDArray[np.int64]:
        """Connected-component label per vertex (via shared edges), (V,) int64.

        Unreferenced vertices get label -1; components are numbered by decreasing size.
        """
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        n = self.vertex_count
        e = self.edges_unique()
        graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
        _, raw = connected_components(graph, directed=False)
        used = np.zeros(n, dtype=bool)
        used[self.faces.ravel()] = True
        labels = np.full(n, -1, dtype=np.int64)
        if not used.any():
            return labels
        ids, counts = np.unique(raw[used], return_counts=True)
        order = ids[np.argsort(-counts, kind="stable")]
        remap = np.full(int(raw.max()) + 1, -1, dtype=np.int64)
        remap[order] = np.arange(len(order), dtype=np.int64)
        labels[used] = remap[raw[used]]
        return labels

    def component_count(self) -> int:
        """Number of edge-connected components (unreferenced vertices do not count)."""
        labels = self.component_labels()
        return int(labels.max() + 1) if labels.size else 0

    def edge_graph(self) -> Any:
        """Sparse symmetric (V, V) matrix of edge lengths (scipy CSR), for surface paths."""
        from scipy.sparse import coo_matrix

        e = self.edges_unique()
        length = np.linalg.norm(self.vertices[e[:, 0]] - self.vertices[e[:, 1]], axis=1)
        # Zero-length edges would vanish from a sparse matrix; keep them as a tiny positive.
        length = np.maximum(length, 1e-12)
        n = self.vertex_count
        rows = np.concatenate([e[:, 0], e[:, 1]])
        cols = np.concatenate([e[:, 1], e[:, 0]])
        return coo_matrix((np.concatenate([length, length]), (rows, cols)), shape=(n, n)).tocsr()

    def surface_distance(self, a: int, b: int) -> float:
        """Shortest path length from vertex ``a`` to ``b`` along mesh edges (inf if apart)."""
        from scipy.sparse.csgraph import dijkstra

        dist = dijkstra(self.edge_graph(), directed=False, indices=int(a))
        return float(dist[int(b)])

    def nearest_vertices(
        self, points: NDArray[np.float64], *, used_only: bool = True
    ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Nearest vertex to each of ``points`` (N, 3): (N,) int64 indices, (N,) distances.

        ``used_only`` skips vertices no face references, so a point is never snapped onto a
        stray bounding-box corner.
        """
        from scipy.spatial import cKDTree

        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        candidates = self.used_vertices() if used_only else np.arange(self.vertex_count)
        if candidates.size == 0:
            raise MeshError(f"{self.source}: mesh has no vertices to snap to")
        tree = cKDTree(self.vertices[candidates])
        dist, idx = tree.query(pts)
        return candidates[np.asarray(idx, dtype=np.int64)], np.asarray(dist, dtype=np.float64)

    # -- derived meshes ------------------------------------------------------------------------

    def without_faces(self, face_indices: NDArray[np.int64] | list[int]) -> Mesh:
        """A copy with the given faces removed; vertices (and their order) are unchanged."""
        drop = np.asarray(face_indices, dtype=np.int64)
        if drop.size and (drop.min() < 0 or drop.max() >= self.face_count):
            raise MeshError(
                f"{self.source}: face index out of range 0..{self.face_count - 1} in removal list"
            )
        keep = np.ones(self.face_count, dtype=bool)
        keep[drop] = False
        return Mesh(
            vertices=self.vertices.copy(),
            faces=self.faces[keep].copy(),
            uvs=None if self.uvs is None else self.uvs.copy(),
            submeshes={k: v.copy() for k, v in self.submeshes.items()},
            source=self.source,
            corner_uvs=None if self.corner_uvs is None else self.corner_uvs[keep].copy(),
            texture=self.texture,
        )

    def open_apertures(self, rings: list[NDArray[np.int64] | list[int]]) -> Mesh:
        """Open the mouth/eyes: remove every face whose three vertices all lie on one ring.

        ``rings`` are closed vertex loops (inner lip contour, eye contours). A face spanning a
        ring's hole has all its corners on that ring; faces of the lips or lids themselves
        always have a corner off the ring. See :meth:`aperture_faces`.
        """
        return self.without_faces(self.aperture_faces(rings))

    def aperture_faces(self, rings: list[NDArray[np.int64] | list[int]]) -> NDArray[np.int64]:
        """Indices of the faces whose three vertices all lie on one of ``rings``, sorted int64."""
        found: list[NDArray[np.int64]] = []
        for ring in rings:
            on_ring = np.zeros(self.vertex_count, dtype=bool)
            on_ring[np.asarray(ring, dtype=np.int64)] = True
            found.append(np.flatnonzero(on_ring[self.faces].all(axis=1)).astype(np.int64))
        if not found:
            return np.zeros(0, dtype=np.int64)
        return np.unique(np.concatenate(found)).astype(np.int64)

    def face_normals_point_inward(self) -> bool:
        """True when the winding makes normals point into the mesh (signed volume < 0).

        Meaningful for a mostly closed surface; the Greta head, for example, is wound inwards.
        Deformation does not care, renderers may need to flip the faces.
        """
        v = self.vertices
        f = self.faces
        centre = v[self.used_vertices()].mean(axis=0)
        a, b, c = v[f[:, 0]] - centre, v[f[:, 1]] - centre, v[f[:, 2]] - centre
        signed = float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum())
        return signed < 0.0


def _validate(mesh: Mesh) -> None:
    v, f, src = mesh.vertices, mesh.faces, mesh.source
    if v.ndim != 2 or v.shape[1] != 3:
        raise MeshError(f"{src}: vertices must be (V, 3), got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise MeshError(f"{src}: faces must be (F, 3) triangles, got shape {f.shape}")
    if v.shape[0] == 0 or f.shape[0] == 0:
        raise MeshError(
            f"{src}: mesh is empty ({v.shape[0]} vertices, {f.shape[0]} faces); "
            "export the face as a triangle mesh"
        )
    finite = np.isfinite(v).all(axis=1)
    if not finite.all():
        bad = int(np.flatnonzero(~finite)[0])
        raise MeshError(
            f"{src}: vertex {bad} (0-based) has a non-finite coordinate {v[bad].tolist()}; "
            f"{int((~finite).sum())} such vertices in all. Fix or remove them in the modelling tool"
        )
    out = (f < 0) | (f >= v.shape[0])
    if out.any():
        bad_face = int(np.flatnonzero(out.any(axis=1))[0])
        raise MeshError(
            f"{src}: face {bad_face} refers to vertex {f[bad_face].tolist()} but the mesh has "
            f"{v.shape[0]} vertices (0..{v.shape[0] - 1}); the file is corrupt or truncated"
        )
    if mesh.uvs is not None and mesh.uvs.shape != (v.shape[0], 2):
        raise MeshError(f"{src}: uvs must be (V, 2) = ({v.shape[0]}, 2), got {mesh.uvs.shape}")
    if mesh.corner_uvs is not None and mesh.corner_uvs.shape != (f.shape[0], 3, 2):
        raise MeshError(
            f"{src}: corner_uvs must be (F, 3, 2) = ({f.shape[0]}, 3, 2), got "
            f"{mesh.corner_uvs.shape}"
        )
    for name, idx in mesh.submeshes.items():
        if idx.size and (idx.min() < 0 or idx.max() >= v.shape[0]):
            raise MeshError(f"{src}: submesh {name!r} refers to a vertex out of range")


def load_mesh(path: str | Path, *, max_vertices: int = MAX_FACE_VERTICES) -> Mesh:
    """Load a triangle mesh keeping the file's vertex order.

    A mesh of more than ``max_vertices`` vertices (after flattening) is refused before it is
    parsed or flattened (:mod:`server.core.mesh_budget`).

    OBJ, PLY, STL, OFF, GLB and glTF are read by trimesh with ``process=False`` (and
    ``maintain_order=True``). A glTF/GLB scene is flattened: every geometry instance is
    transformed by its scene-graph node and appended, and its vertex range is recorded in
    :attr:`Mesh.submeshes` under the geometry's name (the node name when a geometry is used
    twice). Raises :class:`MeshError` naming the file for a missing file, a file that is not a
    triangle mesh, an empty mesh, non-finite vertices or out-of-range faces.
    """
    import trimesh

    p = Path(path)
    src = str(p)
    if p.is_dir():
        raise MeshError(f"{src}: is a directory, not a mesh file; give the mesh file inside it")
    if not p.is_file():
        raise MeshError(f"{src}: {missing_file(p, 'mesh file')}")
    if p.suffix.lower() not in MESH_SUFFIXES:
        raise MeshError(
            f"{src}: unsupported mesh format {p.suffix!r}; use one of {', '.join(MESH_SUFFIXES)}"
        )
    suffix = p.suffix.lower()
    # trimesh falls back to charset_normalizer (not a dependency) for text that is not UTF-8 and
    # reads a malformed binary STL as ASCII: check what trimesh cannot report usefully first.
    upfront = _stl_problem(p) if suffix == ".stl" else _content_problem(p, suffix)
    if upfront:
        raise MeshError(f"{src}: {upfront}")
    check_vertices(src, declared_vertices(p), max_vertices)
    try:
        loaded = trimesh.load(str(p), process=False, maintain_order=True)
    except Exception as exc:  # trimesh raises anything from ValueError to IndexError
        detail = _obj_face_problem(p) if suffix == ".obj" else None
        if detail is None and isinstance(exc, ImportError):
            detail = _utf8_problem(p)
        raise MeshError(
            f"{src}: {detail}"
            if detail
            else f"{src}: not a readable {p.suffix[1:].upper()} mesh ({type(exc).__name__}: {exc})"
        ) from exc

    if suffix == ".obj":
        short = _obj_short_face(p)
        if short:  # trimesh drops such a face silently: one face fewer, no error
            raise MeshError(f"{src}: {short}")
    if isinstance(loaded, trimesh.Scene):
        check_vertices(src, flattened_vertices(loaded), max_vertices, " once flattened")
        return _flatten_scene(loaded, src)
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(
            f"{src}: contains a {type(loaded).__name__}, not a triangle mesh; "
            "export the face as triangles"
        )
    vertices = np.asarray(loaded.vertices, dtype=np.float64)
    if suffix == ".obj":
        _say_dropped_vertices(src, declared_vertices(p), len(vertices))
    faces = np.asarray(loaded.faces, dtype=np.int64).reshape(-1, 3)
    texture = material_texture(loaded, src)
    if suffix == ".obj":
        texture = obj_file_texture(p, src) if texture is None else obj_original_texture(p, texture)
    corners = obj_corner_uvs(p, len(faces)) if texture is not None else None
    return Mesh(
        vertices=vertices,
        faces=faces,
        uvs=_uvs_of(loaded),
        submeshes={},
        source=src,
        corner_uvs=corners,
        texture=texture,
    )


def _say_dropped_vertices(src: str, declared: int | None, loaded: int) -> None:
    """trimesh drops an OBJ's trailing vertices that no face uses when the file has ``vt``
    lines; no kept vertex moves, so FDP indices stay right, but the file's count changes."""
    if declared is not None and loaded < declared:
        log.warning(
            "%s: %d of its %d vertices come after the last one a face uses and were dropped "
            "(no other vertex moved, so feature-point indices are unchanged)",
            src,
            declared - loaded,
            declared,
        )


def _uvs_of(geom: Any) -> NDArray[np.float32] | None:
    uv = getattr(getattr(geom, "visual", None), "uv", None)
    if uv is None:
        return None
    arr = np.asarray(uv, dtype=np.float32)
    if arr.shape != (len(geom.vertices), 2):
        return None
    return arr


def _flatten_scene(scene: Any, src: str) -> Mesh:
    import trimesh

    parts_v: list[NDArray[np.float64]] = []
    parts_f: list[NDArray[np.int64]] = []
    parts_uv: list[NDArray[np.float32] | None] = []
    submeshes: dict[str, NDArray[np.int64]] = {}
    offset = 0
    names_seen: dict[str, int] = {}
    texture: Texture | None = None
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        geom = scene.geometry[geom_name]
        if not isinstance(geom, trimesh.Trimesh):
            log.warning("%s: skipping non-triangle geometry %r", src, geom_name)
            continue
        v = np.asarray(geom.vertices, dtype=np.float64)
        v = v @ np.asarray(transform, dtype=np.float64)[:3, :3].T + transform[:3, 3]
        name = str(geom_name)
        names_seen[name] = names_seen.get(name, 0) + 1
        if names_seen[name] > 1:
            name = str(node)
        parts_v.append(v)
        parts_f.append(np.asarray(geom.faces, dtype=np.int64) + offset)
        parts_uv.append(_uvs_of(geom))
        if texture is None:
            # One image per face: a head's skin is one material; other parts keep their UVs.
            texture = material_texture(geom, src)
        submeshes[name] = np.arange(offset, offset + len(v), dtype=np.int64)
        offset += len(v)
    if not parts_v:
        raise MeshError(
            f"{src}: no triangle geometry found: the file is empty or not a mesh; "
            "export the face as a triangle mesh"
        )
    uvs: NDArray[np.float32] | None = None
    if all(u is not None for u in parts_uv):
        uvs = np.concatenate([u for u in parts_uv if u is not None])
    return Mesh(
        vertices=np.concatenate(parts_v),
        faces=np.concatenate(parts_f),
        uvs=uvs,
        submeshes=submeshes,
        source=src,
        texture=texture if uvs is not None else None,
    )


def _obj_face_problem(path: Path) -> str | None:
    """Name the first OBJ face line whose vertex reference is out of range (trimesh only says
    "index out of bounds"). Negative (relative) references are resolved as OBJ defines them."""
    count = 0
    try:
        with path.open(encoding="utf-8", errors="replace") as fh:
            for lineno, line in enumerate(fh, 1):
                if line.startswith("v "):
                    count += 1
                elif line.startswith("f "):
                    for token in line.split()[1:]:
                        head = token.split("/")[0]
                        try:
                            ref = int(head)
                        except ValueError:
                            return f"line {lineno}: bad face vertex reference {token!r}"
                        index = ref - 1 if ref > 0 else count + ref
                        if ref == 0 or not 0 <= index < count:
                            return (
                                f"line {lineno}: face refers to vertex {ref} but only {count} "
                                "vertices are defined before it (OBJ counts from 1); the file is "
                                "corrupt or truncated"
                            )
    except OSError:
        return None
    return None


_STL_HEADER_BYTES = 84
"""80-byte free-form header plus the little-endian uint32 triangle count."""
_STL_TRIANGLE_BYTES = 50
"""Normal and three vertices (12 float32) plus a 2-byte attribute per triangle."""


_TEXT_MESHES: dict[str, str] = {
    ".obj": "an OBJ mesh",
    ".off": "an OFF mesh",
    ".gltf": "a glTF mesh",
}
"""The mesh formats that are always text, by suffix: binary content there is another file."""


def _content_problem(path: Path, suffix: str) -> str | None:
    """What a text mesh file really is when its bytes are binary (a PNG saved as ``.obj``), with
    what to give instead; None when it looks like text (trimesh then reports its own errors)."""
    expected = _TEXT_MESHES.get(suffix)
    if expected is None:
        return None
    try:
        head = read_head(path)
    except OSError as exc:
        return f"cannot be read ({os_error_reason(exc)})"
    kind = binary_kind(head) or ""
    if kind.endswith("image"):
        fix = (
            "an image is a face's texture: give the mesh file (OBJ, PLY, GLB, glTF, STL or OFF) "
            "and name the image in the .mtl beside an OBJ (map_Kd)"
        )
    elif kind in ("a PLY mesh", "a binary glTF (.glb) mesh"):
        fix = f"rename it to {'.ply' if 'PLY' in kind else '.glb'}"
    else:
        fix = "give the face's mesh file (OBJ, PLY, GLB, glTF, STL or OFF)"
    return wrong_content(head, expected, fix)


def _utf8_problem(path: Path, chunk_bytes: int = 1 << 20) -> str | None:
    """Why ``path`` is not UTF-8 text (offset of the first bad byte), or None when it is.

    Decodes in chunks so that a large file is never held twice in memory.
    """
    import codecs

    decoder = codecs.getincrementaldecoder("utf-8")()
    offset = 0
    try:
        with path.open("rb") as fh:
            while chunk := fh.read(chunk_bytes):
                try:
                    decoder.decode(chunk)
                except UnicodeDecodeError as exc:
                    return (
                        f"not UTF-8 text (byte 0x{chunk[exc.start]:02x} at offset "
                        f"{offset + exc.start}); save the file as UTF-8"
                    )
                offset += len(chunk)
            decoder.decode(b"", final=True)
    except UnicodeDecodeError:
        return f"not UTF-8 text (the file ends inside a multi-byte character at offset {offset})"
    except OSError as exc:
        return f"cannot be read ({exc.strerror})"
    return None


def _stl_problem(path: Path) -> str | None:
    """What is wrong with an STL file trimesh would misreport, or None to let trimesh read it.

    A binary STL is exactly 84 + 50·n bytes for the n triangles its header declares; trimesh
    reads any other file as ASCII STL, which must start with ``solid`` and be text. A file that
    is neither is refused here with the size mismatch, never allocated from the header's count.
    """
    try:
        size = path.stat().st_size
        with path.open("rb") as fh:
            head = fh.read(_STL_HEADER_BYTES)
    except OSError as exc:
        return f"cannot be read ({exc.strerror})"
    if len(head) == _STL_HEADER_BYTES:
        declared = int.from_bytes(head[80:84], "little")
        expected = _STL_HEADER_BYTES + _STL_TRIANGLE_BYTES * declared
        if size == expected:
            return None  # a well-formed binary STL
        binary = (
            f"as a binary STL its header declares {declared} triangles "
            f"(84 + 50 x {declared} = {expected} bytes) but the file has {size} bytes"
        )
    else:
        binary = f"{size} bytes is shorter than the 84-byte header of a binary STL"
    if head.lstrip().lower().startswith(b"solid"):
        text_problem = _utf8_problem(path)
        if text_problem is None:
            return None  # ASCII STL: trimesh parses it and reports its own errors
        return (
            f"starts with 'solid' like an ASCII STL but is {text_problem.split(';')[0]}, and "
            f"{binary}; the file is truncated or corrupt, re-export it"
        )
    return (
        f"not an ASCII STL (it does not start with 'solid') and {binary}; the file is truncated "
        "or corrupt, re-export it"
    )


def _obj_short_face(path: Path) -> str | None:
    """Name the first OBJ face line with fewer than 3 vertices (a line cut short), or None."""
    try:
        with path.open("rb") as fh:
            for lineno, line in enumerate(fh, 1):
                if line.startswith((b"f ", b"f\t")):
                    count = len(line.split()) - 1
                    if count < 3:
                        return (
                            f"line {lineno}: face has {count} vertex reference"
                            f"{'' if count == 1 else 's'}, a face needs at least 3; the file "
                            "is truncated or corrupt"
                        )
    except OSError:
        return None
    return None


def write_obj(mesh: Mesh, path: str | Path, *, material: bool = False) -> list[Path]:
    """Write ``mesh`` as OBJ: ``v`` lines, ``vt`` lines when it has UVs, triangles; the paths
    written, the OBJ first. Vertex order is kept, so :func:`load_mesh` reads the same vertices,
    faces and UVs back.

    UVs per corner (:attr:`Mesh.corner_uvs`, seams kept) are written as distinct ``vt`` lines
    referenced per corner (``f v/vt``); per-vertex UVs as one ``vt`` per vertex. With
    ``material`` and a texture, the image and a ``.mtl`` naming it are written beside the OBJ
    (``<stem>.mtl``, ``<stem>.png`` or ``.jpg``) and the OBJ uses them. Without ``material``
    the OBJ is one self-contained file: a material library beside it is a second file written
    only when asked for (it could replace one already there).
    """
    out = Path(path)
    lines = ["# written by facecast\n"]
    written = [out]
    if material and mesh.texture is not None:
        lines.append(f"mtllib {out.stem}.mtl\nusemtl skin\n")
        written.extend(write_material(mesh.texture, out.with_suffix(".mtl")))
    lines.extend(f"v {x:.9g} {y:.9g} {z:.9g}\n" for x, y, z in mesh.vertices.tolist())
    one_based = mesh.faces + 1
    if mesh.corner_uvs is not None:
        table, index = np.unique(mesh.corner_uvs.reshape(-1, 2), axis=0, return_inverse=True)
        lines.extend(f"vt {u:.9g} {v:.9g}\n" for u, v in table.tolist())
        refs = np.stack([one_based, index.reshape(-1, 3) + 1], axis=2).reshape(-1, 6)
        lines.extend("f {}/{} {}/{} {}/{}\n".format(*row) for row in refs.tolist())
    elif mesh.uvs is not None:
        lines.extend(f"vt {u:.9g} {v:.9g}\n" for u, v in mesh.uvs.tolist())
        lines.extend(f"f {a}/{a} {b}/{b} {c}/{c}\n" for a, b, c in one_based.tolist())
    else:
        lines.extend(f"f {a} {b} {c}\n" for a, b, c in one_based.tolist())
    out.write_text("".join(lines), encoding="utf-8")
    return written
