"""Scoring a deformer: the lip-crossing detector."""

from __future__ import annotations

import numpy as np

from server.bench.fidelity.scoring import INNER_LIP_PAIRS, lip_crossings


def test_lip_crossing_detector() -> None:
    neutral = np.zeros((468, 3))
    for upper, lower in INNER_LIP_PAIRS:
        neutral[upper, 1], neutral[lower, 1] = 0.1, -0.1
    still = np.zeros_like(neutral)
    assert not lip_crossings(neutral, still)
    opened = still.copy()
    opened[[lo for _, lo in INNER_LIP_PAIRS], 1] = -1.0
    assert not lip_crossings(neutral, opened)
    crossed = still.copy()
    upper, lower = INNER_LIP_PAIRS[4]
    crossed[upper, 1] = -0.3  # one upper vertex drops below its lower partner
    assert lip_crossings(neutral, crossed)
