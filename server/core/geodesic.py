"""Surface distances on a triangle mesh: the edge graph, geodesic Voronoi regions, FP neighbours.

"Surface distance" is the paper's: the sum of neutral-pose edge lengths along the shortest
edge path (docs/ALGORITHM.md §1). Holes (mouth, eyes) matter only through connectivity, which is
why everything here works on the edge graph and never on Euclidean distance.

Shapes: vertices (V, 3) float64 mesh units; triangles (F, 3) int; sources (K,) vertex indices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from server.errors import WeightsError

# Relative slack when deciding that two path lengths are "the same": exact float ties are the
# case that matters (mirror-symmetric meshes sum identical edge lengths), rounding noise must not
# turn a strict inequality into a tie.
_TIE_RTOL = 1e-12


@dataclass(frozen=True, slots=True)
class EdgeGraph:
    """The mesh's undirected edge graph as a symmetric CSR matrix of edge lengths.

    Attributes:
        matrix: scipy ``csr_matrix`` (V, V) float64, entry (u, w) = |v_u - v_w| for each edge.
        edges: (E, 2) int64 unique undirected edges, u < w.
        lengths: (E,) float64 edge lengths, mesh units.
    """

    matrix: object
    edges: NDArray[np.int64]
    lengths: NDArray[np.float64]

    @property
    def indptr(self) -> NDArray[np.int32]:
        return self.matrix.indptr  # type: ignore[attr-defined,no-any-return]

    @property
    def indices(self) -> NDArray[np.int32]:
        return self.matrix.indices  # type: ignore[attr-defined,no-any-return]

    @property
    def data(self) -> NDArray[np.float64]:
        return self.matrix.data  # type: ignore[attr-defined,no-any-return]


def unique_edges(
    triangles: NDArray[np.integer], n_vertices: int | None = None
) -> NDArray[np.int64]:
    """(E, 2) int64 unique undirected edges (u < w) of (F, 3) triangles, sorted."""
    tri = np.asarray(triangles, dtype=np.int64)
    if tri.size == 0:
        return np.empty((0, 2), dtype=np.int64)
    n = int(tri.max()) + 1 if n_vertices is None else n_vertices
    a = tri.reshape(-1)
    b = tri[:, [1, 2, 0]].reshape(-1)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    # One int64 key per edge, then sort + dedupe: measured ~15x faster than np.unique on
    # numpy 2.x for the 600k half-edges of a 100k-vertex face, and far faster than axis=0.
    key = unique_int((lo * n + hi)[lo != hi])
    return np.stack([key // n, key % n], axis=1)


def unique_int(keys: NDArray[np.int64]) -> NDArray[np.int64]:
    """Sorted unique values of an int64 array."""
    k = np.sort(keys)
    if k.size == 0:
        return k
    keep = np.empty(k.size, dtype=np.bool_)
    keep[0] = True
    np.not_equal(k[1:], k[:-1], out=keep[1:])
    return k[keep]


def unfolded_shortcuts(
    vertices: NDArray[np.floating], triangles: NDArray[np.integer]
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Straight surface paths across each interior edge: (S, 2) vertex pairs (a < b), lengths.

    For two triangles (u, w, a) and (w, u, b) sharing the edge uw, unfold them into one plane;
    when the straight segment a-b crosses the open edge uw it lies on the surface, and its
    length is a shorter surface path than either a-u-b or a-w-b. Adding these pairs to the
    edge graph makes Dijkstra's distances much closer to true geodesics (edge paths zigzag:
    up to ~8 % too long on a regular triangulation, and direction-dependent), while every
    distance stays the length of a real path on the surface, so holes still separate.
    Edges with more or fewer than two triangles (borders, non-manifold) get no shortcut; a
    pair found across two edges keeps the shorter length; pairs that are already mesh edges
    are left out (the edge is the straight chord, never longer).
    """
    verts = np.ascontiguousarray(vertices, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    if tri.size == 0:
        return np.empty((0, 2), dtype=np.int64), np.empty(0)
    n = verts.shape[0]
    # Half-edges u -> w with the opposite corner o, for every triangle side.
    u = tri.reshape(-1)
    w = tri[:, [1, 2, 0]].reshape(-1)
    o = tri[:, [2, 0, 1]].reshape(-1)
    lo, hi = np.minimum(u, w), np.maximum(u, w)
    key = lo * n + hi
    order = np.argsort(key)  # pairs are symmetric in their two half-edges: any order will do
    k_sorted = key[order]
    starts = np.flatnonzero(np.r_[True, k_sorted[1:] != k_sorted[:-1]])
    counts = np.diff(np.r_[starts, k_sorted.size])
    pair = starts[counts == 2]
    first, second = order[pair], order[pair + 1]
    a, b = o[first], o[second]
    ends = np.stack([lo[first], hi[first]], axis=1)
    dist = np.empty(a.size)
    _unfold(verts, ends, a, b, dist)
    ok = np.isfinite(dist)
    pa, pb, dist = np.minimum(a, b)[ok], np.maximum(a, b)[ok], dist[ok]
    pkey = pa * n + pb
    mesh_keys = unique_int(k_sorted)
    at = np.minimum(np.searchsorted(mesh_keys, pkey), max(mesh_keys.size - 1, 0))
    fresh = mesh_keys[at] != pkey
    pkey, dist = pkey[fresh], dist[fresh]
    if pkey.size == 0:
        return np.empty((0, 2), dtype=np.int64), np.empty(0)
    srt = np.argsort(pkey, kind="stable")
    pkey, dist = pkey[srt], dist[srt]
    group = np.flatnonzero(np.r_[True, pkey[1:] != pkey[:-1]])
    dist = np.minimum.reduceat(dist, group)
    pkey = pkey[group]
    return np.stack([pkey // n, pkey % n], axis=1), dist


def _unfold_py(
    verts: NDArray[np.float64],
    ends: NDArray[np.int64],
    a: NDArray[np.int64],
    b: NDArray[np.int64],
    out: NDArray[np.float64],
) -> None:
    """out[i] = unfolded |a_i b_i| across edge ends[i], or inf (compiled by numba)."""
    for i in range(a.shape[0]):
        u, w, p, q = ends[i, 0], ends[i, 1], a[i], b[i]
        out[i] = np.inf
        if p == q:
            continue
        ex = verts[w, 0] - verts[u, 0]
        ey = verts[w, 1] - verts[u, 1]
        ez = verts[w, 2] - verts[u, 2]
        length = np.sqrt(ex * ex + ey * ey + ez * ez)
        if length == 0.0:
            continue
        ex, ey, ez = ex / length, ey / length, ez / length
        px, py, pz = verts[p, 0] - verts[u, 0], verts[p, 1] - verts[u, 1], verts[p, 2] - verts[u, 2]
        qx, qy, qz = verts[q, 0] - verts[u, 0], verts[q, 1] - verts[u, 1], verts[q, 2] - verts[u, 2]
        xa = px * ex + py * ey + pz * ez
        xb = qx * ex + qy * ey + qz * ez
        ya2 = px * px + py * py + pz * pz - xa * xa
        yb2 = qx * qx + qy * qy + qz * qz - xb * xb
        if ya2 <= 0.0 or yb2 <= 0.0:
            continue
        ya, yb = np.sqrt(ya2), np.sqrt(yb2)
        cross = xa + (xb - xa) * ya / (ya + yb)  # where the unfolded a-b meets the edge line
        if 0.0 < cross < length:
            out[i] = np.sqrt((xa - xb) ** 2 + (ya + yb) ** 2)


_unfold = numba.njit(cache=True, nogil=True)(_unfold_py)


def edge_graph(
    vertices: NDArray[np.floating],
    triangles: NDArray[np.integer],
    *,
    unfolded: bool = False,
) -> EdgeGraph:
    """Build the symmetric edge-length graph of a triangle mesh.

    With ``unfolded`` the graph also holds the :func:`unfolded_shortcuts` (a finer surface
    metric; they count as edges for region adjacency too), after the mesh edges in ``edges``.

    Zero-length edges (coincident vertices) get a tiny positive length: csgraph would otherwise
    treat an explicit 0 as "no edge" in some code paths, silently splitting the surface.
    """
    from scipy.sparse import csr_matrix

    verts = np.asarray(vertices, dtype=np.float64)
    n = verts.shape[0]
    tri = np.asarray(triangles, dtype=np.int64)
    if tri.size and (tri.min() < 0 or tri.max() >= n):
        raise WeightsError(
            f"triangles reference vertex {int(tri.max())} but the mesh has {n} vertices"
        )
    edges = unique_edges(tri, n)
    lengths = np.linalg.norm(verts[edges[:, 0]] - verts[edges[:, 1]], axis=1)
    if unfolded:
        extra, extra_len = unfolded_shortcuts(verts, tri)
        edges = np.concatenate([edges, extra])
        lengths = np.concatenate([lengths, extra_len])
    if lengths.size:
        scale = float(lengths.max()) or 1.0
        np.maximum(lengths, scale * 1e-12, out=lengths)
    rows = np.concatenate([edges[:, 0], edges[:, 1]])
    cols = np.concatenate([edges[:, 1], edges[:, 0]])
    data = np.concatenate([lengths, lengths])
    # Column order within a row does not matter to csgraph or to the region kernel.
    matrix = csr_matrix((data, (rows, cols)), shape=(n, n))
    return EdgeGraph(matrix, edges, lengths)


def distances_from(
    graph: EdgeGraph, sources: NDArray[np.integer], limit: float = np.inf
) -> NDArray[np.float64]:
    """(len(sources), V) float64 surface distances from each source; ``inf`` beyond ``limit``."""
    from scipy.sparse.csgraph import dijkstra

    src = np.asarray(sources, dtype=np.int64)
    if src.size == 0:
        n = int(graph.matrix.shape[0])  # type: ignore[attr-defined]
        return np.empty((0, n))
    # The matrix is symmetric: directed=True gives the same distances without the transpose
    # scipy builds on every undirected call (~0.1 s per call at 1M vertices).
    out = dijkstra(graph.matrix, directed=True, indices=src, limit=float(limit))
    return np.atleast_2d(np.asarray(out, dtype=np.float64))


@dataclass(frozen=True, slots=True)
class Voronoi:
    """Geodesic Voronoi partition of the vertices among a set of sources.

    Attributes:
        distance: (V,) float64 distance to the nearest source (``inf`` if unreachable).
        region: (V,) int64 position in ``sources`` of the owning source, -1 if unreachable.
            Ties are broken by (distance, source position), as docs/ALGORITHM.md §2.1 fixes.
        owners: (V, ceil(S / 64)) uint64 bitset of *every* nearest source (all the tied
            ones). Neighbour detection uses it, so that a tie on a mirror plane does not make
            the left FP a neighbour while its mirror image is not.
    """

    distance: NDArray[np.float64]
    region: NDArray[np.int64]
    owners: NDArray[np.uint64]


def voronoi(graph: EdgeGraph, sources: NDArray[np.integer]) -> Voronoi:
    """Grow a region from every source at once; each vertex joins the first that reaches it.

    scipy's multi-source Dijkstra gives the distances, but its choice among equally near
    sources depends on heap order. We re-derive the owners deterministically, visiting vertices
    by increasing distance: a vertex's nearest sources are the union of those of its
    neighbours that lie on one of its shortest paths, and its region the lowest of them.
    """
    from scipy.sparse.csgraph import dijkstra

    src = np.asarray(sources, dtype=np.int64)
    n = int(graph.matrix.shape[0])  # type: ignore[attr-defined]
    words = max(1, (src.size + 63) // 64)
    if src.size == 0:
        return Voronoi(
            np.full(n, np.inf), np.full(n, -1, dtype=np.int64), np.zeros((n, 1), np.uint64)
        )
    dist = np.asarray(dijkstra(graph.matrix, directed=True, indices=src, min_only=True))
    order = np.argsort(dist, kind="stable")
    region = np.full(n, -1, dtype=np.int64)
    owners = np.zeros((n, words), dtype=np.uint64)
    _assign_regions(
        graph.indptr.astype(np.int64),
        graph.indices.astype(np.int64),
        graph.data,
        dist,
        order.astype(np.int64),
        src,
        _TIE_RTOL,
        region,
        owners,
    )
    return Voronoi(dist, region, owners)


def _assign_regions_py(
    indptr: NDArray[np.int64],
    indices: NDArray[np.int64],
    data: NDArray[np.float64],
    dist: NDArray[np.float64],
    order: NDArray[np.int64],
    sources: NDArray[np.int64],
    rtol: float,
    region: NDArray[np.int64],
    owners: NDArray[np.uint64],
) -> None:
    """Fill ``region`` and ``owners`` (compiled by numba)."""
    n = dist.shape[0]
    words = owners.shape[1]
    is_source = np.full(n, -1, dtype=np.int64)
    for s in range(sources.shape[0]):
        if is_source[sources[s]] < 0:
            is_source[sources[s]] = s
    for t in range(n):
        v = order[t]
        dv = dist[v]
        if not np.isfinite(dv):
            break
        if is_source[v] >= 0:
            s = is_source[v]
            region[v] = s
            owners[v, s // 64] = np.uint64(1) << np.uint64(s % 64)
            continue
        best = -1
        slack = dv * rtol
        for k in range(indptr[v], indptr[v + 1]):
            u = indices[k]
            ru = region[u]
            if ru >= 0 and dist[u] + data[k] <= dv + slack:
                if best < 0 or ru < best:
                    best = ru
                for w in range(words):
                    owners[v, w] |= owners[u, w]
        region[v] = best


def _pair_bounds_py(
    edges: NDArray[np.int64],
    lengths: NDArray[np.float64],
    dist: NDArray[np.float64],
    owners: NDArray[np.uint64],
    n_sources: int,
) -> NDArray[np.float64]:
    """(S, S) min over joining edges of dist(u) + |uw| + dist(w); inf for non-neighbours."""
    bound = np.full((n_sources, n_sources), np.inf)
    words = owners.shape[1]
    for e in range(edges.shape[0]):
        u, w = edges[e, 0], edges[e, 1]
        if not (np.isfinite(dist[u]) and np.isfinite(dist[w])):
            continue
        through = dist[u] + lengths[e] + dist[w]
        same = True
        for x in range(words):
            if owners[u, x] != owners[w, x]:
                same = False
        if same:  # any pair in a shared owner set is handled by the tied-vertex pass below
            continue
        for xa in range(words):
            a_bits = owners[u, xa]
            while a_bits:
                low = a_bits & (~a_bits + np.uint64(1))
                i = xa * 64 + _bit_index(low)
                a_bits ^= low
                for xb in range(words):
                    b_bits = owners[w, xb]
                    while b_bits:
                        lowb = b_bits & (~b_bits + np.uint64(1))
                        j = xb * 64 + _bit_index(lowb)
                        b_bits ^= lowb
                        if i != j and through < bound[i, j]:
                            bound[i, j] = through
                            bound[j, i] = through
    # A tied vertex is itself on the border of all its regions.
    for v in range(owners.shape[0]):
        if not np.isfinite(dist[v]):
            continue
        count = 0
        for x in range(words):
            bits = owners[v, x]
            while bits:
                bits &= bits - np.uint64(1)
                count += 1
        if count < 2:
            continue
        ids = np.empty(count, dtype=np.int64)
        c = 0
        for x in range(words):
            bits = owners[v, x]
            while bits:
                low = bits & (~bits + np.uint64(1))
                ids[c] = x * 64 + _bit_index(low)
                c += 1
                bits ^= low
        for a in range(count):
            for b in range(a + 1, count):
                if 2.0 * dist[v] < bound[ids[a], ids[b]]:
                    bound[ids[a], ids[b]] = 2.0 * dist[v]
                    bound[ids[b], ids[a]] = 2.0 * dist[v]
    return bound


def _bit_index_py(bit: np.uint64) -> int:
    """Position of the single set bit of ``bit``."""
    i = 0
    while bit > np.uint64(1):
        bit >>= np.uint64(1)
        i += 1
    return i


_bit_index = numba.njit(cache=True, inline="always")(_bit_index_py)
_assign_regions = numba.njit(cache=True)(_assign_regions_py)
_pair_bounds = numba.njit(cache=True)(_pair_bounds_py)


def region_adjacency(
    graph: EdgeGraph, vor: Voronoi, n_sources: int
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Pairs of neighbouring regions (an edge joins them) and an upper bound on their distance.

    Tied vertices count for every region they are nearest to (see :class:`Voronoi`).

    Returns:
        pairs: (M, 2) int64 region pairs (i < j), sorted.
        bound: (M,) float64 — for each pair, min over joining edges (u, w) of
            dist(u) + |uw| + dist(w), an upper bound on the source-to-source surface distance.
    """
    bounds = np.asarray(
        _pair_bounds(graph.edges, graph.lengths, vor.distance, vor.owners, n_sources)
    )
    i, j = np.triu_indices(n_sources, 1)
    ok = np.isfinite(bounds[i, j])
    pairs = np.stack([i[ok], j[ok]], axis=1).astype(np.int64)
    return pairs, bounds[i[ok], j[ok]].astype(np.float64)
