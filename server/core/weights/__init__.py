"""Feature-point deformation weights: the initialisation step of docs/ALGORITHM.md §2-§5.

Given a mesh and its feature points (FPs), compute for every vertex P and every FP_i that
influences it the weight W_iP (eq. 3/4) and the normalised linear coefficient of eq. (5):

    c_iP = (W_iP / d_iP) / sum_k (W_kP / d_kP)     [x min(1, sum_k W_kP) in robust modes, fix 2]

so that a frame is ``delta_P = sum_i c_iP D_i``. One table per distinct per-axis control set (§4).

Modes (§5): ``faithful`` = fixes 1, 3, 8, 9, 10; ``robust`` (default) = + 2, 4, 5;
``continuous`` = robust + 6. All arithmetic is float64.

Surface distance (§1, §9.1): ``faithful`` uses shortest edge paths, the paper's reading;
``robust`` and ``continuous`` default to the finer *unfolded* metric (edge paths plus the
straight path across each pair of adjacent triangles), which removes most of the edge-path
zigzag without ever crossing a hole. ``WeightParams.support_scale`` (§9.2) widens every support
and ``WeightParams.two_scale`` (§9.3) splits the FPs into coarse and detail levels. Each was
measured on a tracked real face (``facecast bench fidelity --variants``).

The modules, in the order of the computation:

* :mod:`~server.core.weights.params`: :class:`Mode`, :class:`Metric`, :class:`WeightParams`;
* :mod:`~server.core.weights.compute`: :func:`compute_weights`, the entry point;
* :mod:`~server.core.weights.control_set`: one control set's table (regions, influence sets,
  the eq. (5) normalisation and fixes 1/2/3/8);
* :mod:`~server.core.weights.influence`: one FP's influence set (§2.2-§2.5), with the
  numba-compiled kernel of eqs. (1)-(2) and fixes 4-6;
* :mod:`~server.core.weights.two_scale`: the two-level option;
* :mod:`~server.core.weights.tables`: :class:`WeightTable` and :class:`Weights`, the result.

Shapes: vertices (V, 3) float64 mesh units; triangles (F, 3) int; fp_vertices (K,) int64;
masks (K, 3) bool (True = the FP is a control point along that axis).
"""
