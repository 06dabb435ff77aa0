"""One FP's influence set: eqs. (1)-(4) and fixes 4-6 by hand (docs/ALGORITHM.md §2.2-§2.5, §5),
the compiled kernel against its NumPy statement, and growth through passing vertices only."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.core.weights.compute import compute_weights
from server.core.weights.params import Mode, WeightParams
from server.core.weights.tables import Weights


def _strip(width: int, length: int) -> tuple[np.ndarray, np.ndarray]:
    """A planar strip of unit squares, x in 0..width, y in 0..length."""
    xs, ys = np.meshgrid(np.arange(width + 1.0), np.arange(length + 1.0))
    v = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    tris = []
    for j in range(length):
        for i in range(width):
            a, b = j * (width + 1) + i, j * (width + 1) + i + 1
            c, d = a + width + 1, b + width + 1
            tris += [[a, b, d], [a, d, c]]
    return v, np.asarray(tris)


def test_faithful_one_neighbour_reach_is_unbounded_robust_is_capped() -> None:
    """Defect 4: with one neighbour, d = d12 / cos(theta) grows without bound, so the faithful
    search must widen past its first Dijkstra limit; robust caps d at d_cap = max d_ij."""
    v, t = _strip(2, 30)
    fps = np.array([0, 2])  # (0, 0) and (2, 0): d_12 = 2, and the strip runs 30 up
    faithful = compute_weights(v, t, fps, params=WeightParams(Mode.FAITHFUL))
    robust = compute_weights(v, t, fps, params=WeightParams(Mode.ROBUST))
    reach_f = faithful.tables[0].distance[faithful.tables[0].columns == 0].max()
    reach_r = robust.tables[0].distance[robust.tables[0].columns == 0].max()
    assert reach_r <= 2.0
    assert reach_f > 8.0  # four times the first search radius


def _weight_of(w: Weights, vertex: int, fp: int) -> float:
    t = w.tables[0]
    lo, hi = t.indptr[vertex], t.indptr[vertex + 1]
    hit = np.flatnonzero(t.columns[lo:hi] == fp)
    return float(t.weight[lo + hit[0]]) if hit.size else 0.0


def test_equations_2_to_4_by_hand() -> None:
    """FP A = (0,0), its one neighbour B = (2,0), d_AB = 2 (docs/ALGORITHM.md §2.3-§2.4).

    At P = (1,1): theta = 45 deg, d_AP = sqrt(2) (diagonal edge). Faithful: d = d_AB / cos =
    2 sqrt(2), W = sin(pi/2 (1 - 1/2)) = sin(pi/4). Robust caps d at d_cap = 2 (fix 4):
    W = sin(pi/2 (1 - sqrt(2)/2)).
    At Q = (0,1): theta = 90 deg, nothing passes eq. (1). Faithful: A has no influence;
    robust uses d = d_cap (fix 5): W = sin(pi/2 (1 - 1/2)).
    """
    v, t = _strip(2, 4)
    fps = np.array([0, 2])
    p, q = 4, 3  # (1, 1) and (0, 1)
    faithful = compute_weights(v, t, fps, params=WeightParams(Mode.FAITHFUL))
    robust = compute_weights(v, t, fps, params=WeightParams(Mode.ROBUST))
    assert _weight_of(faithful, p, 0) == pytest.approx(math.sin(math.pi / 4))
    assert _weight_of(robust, p, 0) == pytest.approx(math.sin(math.pi / 2 * (1 - math.sqrt(2) / 2)))
    assert _weight_of(faithful, q, 0) == 0.0
    assert _weight_of(robust, q, 0) == pytest.approx(math.sin(math.pi / 4))


def test_equation_2_two_neighbours_and_continuous_by_hand() -> None:
    """A = (0,0) with neighbours B = (2,0) (d_AB = 2) and C = (0,3) (d_AC = 3); P = (1,1).

    Both angles are 45 deg, so eq. (2) gives d = (2 cos + 3 cos) / (2 cos) = 2.5 and
    W = sin(pi/2 (1 - sqrt(2)/2.5)) in faithful and robust. Continuous (fix 6) averages
    e_j = min(d_Aj / cos, d_cap = 3): d = (2 sqrt(2) + 3) / 2.
    """
    v, t = _strip(2, 4)
    fps = np.array([0, 2, 9])
    p = 4
    two = math.sin(math.pi / 2 * (1 - math.sqrt(2) / 2.5))
    cont = math.sin(math.pi / 2 * (1 - math.sqrt(2) / ((2 * math.sqrt(2) + 3) / 2)))
    for mode, expected in ((Mode.FAITHFUL, two), (Mode.ROBUST, two), (Mode.CONTINUOUS, cont)):
        w = compute_weights(v, t, fps, params=WeightParams(mode))
        assert _weight_of(w, p, 0) == pytest.approx(expected, rel=1e-12), mode


@pytest.mark.parametrize("mode", list(Mode))
@pytest.mark.parametrize("limit", [np.pi / 2, 1.0])
def test_limit_distance_kernel_matches_numpy(mode: Mode, limit: float) -> None:
    """The compiled eq. (1)-(2) kernel against its NumPy statement, ties and zeros included."""
    from server.core.weights.influence import (
        MODE_CODE,
        limit_distance_kernel,
        limit_distance_reference,
    )

    rng = np.random.default_rng(7)
    verts = rng.integers(-3, 4, size=(400, 3)).astype(np.float64)  # a lattice: many exact ties
    origin = 0
    verts[origin] = 0.0
    nb_pos = np.concatenate([rng.integers(-3, 4, size=(6, 3)).astype(np.float64), [[0, 0, 0]]])
    d_nb = np.sort(rng.uniform(1.0, 5.0, size=7))
    d_nb[3] = d_nb[2]  # equal neighbour distances too
    reached = np.arange(1, 400)
    got = np.empty(reached.size)
    limit_distance_kernel(
        verts, reached, origin, nb_pos, d_nb, MODE_CODE[mode], np.cos(limit), d_nb.max(), got
    )
    want = limit_distance_reference(verts, reached, origin, nb_pos, d_nb, mode, limit)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_influence_grows_only_through_passing_vertices() -> None:
    """§2.5: a passing vertex cut off from its FP by non-passing ones is not influenced."""
    from server.core.geodesic import edge_graph
    from server.core.weights.influence import component_with

    # A strip 0-1-2-3-4-5 (two rows of triangles); FP at vertex 0.
    verts = np.array([[i, 0.0, 0.0] for i in range(6)] + [[i, 1.0, 0.0] for i in range(6)])
    tris = [[i, i + 1, i + 7] for i in range(5)] + [[i, i + 7, i + 6] for i in range(5)]
    graph = edge_graph(verts, np.asarray(tris))
    cand = np.array([1, 2, 6, 7, 4, 5, 10, 11])  # columns 3 (vertices 3 and 9) do not pass
    keep = component_with(graph, 0, cand)
    assert dict(zip(cand.tolist(), keep.tolist(), strict=True)) == {
        1: True, 2: True, 6: True, 7: True, 4: False, 5: False, 10: False, 11: False
    }  # fmt: skip
