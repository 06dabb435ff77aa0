"""The parameters of the weights' initialisation: the mode, the distance metric and the options.

The modes are the fix sets of docs/ALGORITHM.md §5; the metric, ``support_scale`` and
``two_scale`` are the measured options of §9 (section and fix numbers on this page refer to
docs/ALGORITHM.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

from server.errors import WeightsError

ALGORITHM_VERSION = 3
"""Bumped whenever the weights a given input produces change (invalidates caches)."""

ProgressFn = Callable[[str, int, int], None]
"""progress(stage, done, total): called during long computations."""


class Mode(StrEnum):
    """Which of the §5 fixes apply: ``faithful`` = fixes 1, 3, 8, 9, 10; ``robust`` (default)
    = faithful + 2, 4, 5; ``continuous`` = robust + 6."""

    FAITHFUL = "faithful"
    ROBUST = "robust"
    CONTINUOUS = "continuous"

    @classmethod
    def parse(cls, value: str | Mode) -> Mode:
        try:
            return cls(value)
        except ValueError:
            names = ", ".join(m.value for m in cls)
            raise WeightsError(f"unknown weights mode {value!r}: use one of {names}") from None


class Metric(StrEnum):
    """How surface distance is measured (§1, §9.1)."""

    EDGES = "edges"
    """Shortest path along mesh edges: the [impl] reading of the paper (faithful)."""
    UNFOLDED = "unfolded"
    """Edges plus straight paths across each pair of adjacent triangles
    (:func:`server.core.geodesic.unfolded_shortcuts`): still the length of a real surface path,
    but without most of the edge-path zigzag (measured on the tracked real face: robust mean
    error -2 %, p95 -10 %, ``facecast bench fidelity --variants``)."""


@dataclass(frozen=True, slots=True)
class WeightParams:
    """Tunable parameters of the initialisation.

    ``angle_limit``: the eq. (1) limit in radians, in (0, pi/2]: a neighbour FP_j counts for the
    distance d of FP_i at P only if the angle (P - FP_i, FP_j - FP_i) is strictly below it.

    ``metric``: surface distance; ``None`` picks the mode's default: edge paths for
    ``faithful`` (the reference of §5), unfolded paths for ``robust`` and ``continuous``.

    ``support_scale``: robust/continuous only (§9.2): multiplies every FP's d_i(P) (and its
    cap), so that neighbouring supports overlap instead of ending exactly at the neighbour FP.
    1 is the paper; > 1 softens the flat plateau of eq. (5) around each FP (measured on the
    tracked face: 1.15 lowers the robust mean error a further ~2 %, p95 ~10 %; not the default,
    one take is too little evidence to tune on). Interpolation at the FPs is kept by fix 1.

    ``two_scale``: robust/continuous only: two-level interpolation (§9.3,
    :func:`server.core.weights.two_scale.two_scale_table`). Isolated FPs interpolate the broad
    motion with the mode's weights; every other FP adds its residual with a short isotropic
    support (``DETAIL_SUPPORT_RATIO`` x its second-nearest neighbour distance), so a dense
    cluster's motion (the lip corners) no longer reaches across an FP-free ring of skin at full
    strength. Still linear, interpolating, and a partition of unity where the coarse coverage
    is >= 1, but coefficients may be negative or above 1 (the residual correction). Measured on
    the tracked face: mean -8 %, p95 -32 %; not the default (eyes and cheeks slightly worse,
    one take). Weights caches must key on it.
    """

    mode: Mode = Mode.ROBUST
    angle_limit: float = math.pi / 2
    metric: Metric | None = None
    support_scale: float = 1.0
    two_scale: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "mode", Mode.parse(self.mode))
        if not (0.0 < self.angle_limit <= math.pi / 2 + 1e-12):
            raise WeightsError(
                f"angle_limit = {self.angle_limit!r} rad: must be in (0, pi/2] "
                "(eq. 2 needs positive cosines)"
            )
        if self.metric is None:
            default = Metric.EDGES if self.mode is Mode.FAITHFUL else Metric.UNFOLDED
            object.__setattr__(self, "metric", default)
        else:
            try:
                object.__setattr__(self, "metric", Metric(self.metric))
            except ValueError:
                names = ", ".join(m.value for m in Metric)
                raise WeightsError(f"unknown metric {self.metric!r}: use one of {names}") from None
        if not (math.isfinite(self.support_scale) and 1.0 <= self.support_scale <= 4.0):
            raise WeightsError(
                f"support_scale = {self.support_scale!r}: must be in [1, 4] (1 = the paper)"
            )
        if self.mode is Mode.FAITHFUL and self.support_scale != 1.0:
            raise WeightsError("support_scale != 1 is not the paper: use robust or continuous")
        object.__setattr__(self, "two_scale", bool(self.two_scale))
        if self.mode is Mode.FAITHFUL and self.two_scale:
            raise WeightsError(
                "two_scale needs the coverage fade (fix 2): use robust or continuous"
            )
