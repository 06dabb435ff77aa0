"""The structure a calibrated semantics is held to: zones, sides, mirror symmetry."""

from __future__ import annotations

import numpy as np

from client.tracking.calibration_prior import fap_mirror, mirrored, support
from client.tracking.landmark_model import landmark_model
from protocol.feature_points import FeaturePoint
from protocol.semantics import shipped_semantics, standard_semantics

FP = FeaturePoint.parse
UPPER = ("2.2", "2.6", "2.7", "8.1", "8.5", "8.6", "8.9", "8.10")
JAW_AND_LOWER_LIP = (3, 5, 10, 11, 14, 15, 16, 18, 52, 57, 58)


def test_the_jaw_and_lower_lip_never_move_the_upper_lip() -> None:
    points = landmark_model().feature_points
    allowed = support(points)
    for label in (*UPPER, "9.15", "3.1", "4.1"):
        k = points.index(FP(label))
        assert not allowed[k, [n - 1 for n in JAW_AND_LOWER_LIP]].any(), label


def test_a_left_fap_moves_only_left_and_midline_points() -> None:
    points = landmark_model().feature_points
    allowed = support(points)
    for n in (19, 31, 53, 59):  # left eyelid, left brow, left lip corner
        moved = [p for k, p in enumerate(points) if allowed[k, n - 1]]
        assert moved
        assert all(p.side >= 0 for p in moved), (n, [str(p) for p in moved if p.side < 0])


def test_the_standard_semantics_lies_inside_the_support() -> None:
    points = landmark_model().feature_points
    allowed = support(points)
    std = standard_semantics()
    for k, p in enumerate(points):
        row = std.row_of(p)
        if row is not None:
            moved = np.flatnonzero(np.any(row != 0, axis=0))
            assert allowed[k, moved].all(), str(p)


def test_fap_mirrors_pair_left_and_right_and_flip_the_sideways_midline_faps() -> None:
    mirror, parity = fap_mirror()
    pairs = {(6, 7), (19, 20), (31, 32), (53, 54), (59, 60), (61, 62)}
    for a, b in pairs:
        assert (mirror[a - 1] + 1, mirror[b - 1] + 1) == (b, a)
    assert mirror[2] == 2
    assert parity[2] == 1.0
    assert parity[14] == -1.0
    assert parity[63] == -1.0


def test_the_standard_and_the_shipped_semantics_are_mirror_symmetric() -> None:
    for sem in (standard_semantics(), shipped_semantics()):
        points = list(sem.points)
        own = [p for p in points if p.mirror in sem.points]
        idx = [points.index(p) for p in own]
        coef = sem.coefficients[idx]
        np.testing.assert_allclose(mirrored(coef, own), coef, atol=2e-6, err_msg=sem.name)
