"""The synthetic performer of ``tests/support/tracking.py`` is sane: plausible FAPU, left at +x,
feature points moved by the FAPs asked for."""

from __future__ import annotations

import numpy as np

from protocol.faps import Fapu
from protocol.feature_points import FeaturePoint
from tests.support.tracking import (
    load_face,
    synth_fapu0,
    synth_track,
)

# -- the synthetic face itself ------------------------------------------------------------------


def test_synthetic_face_has_plausible_fapu() -> None:
    fapu0 = synth_fapu0(load_face())
    assert fapu0 == {
        Fapu.IRISD: 11.0,
        Fapu.ES: 64.0,
        Fapu.ENS: 45.0,
        Fapu.MNS: 30.0,
        Fapu.MW: 50.0,
    }


def test_synthetic_face_left_points_are_at_plus_x() -> None:
    face = load_face()
    for fp, p in zip(face.labels, face.points, strict=True):
        assert np.sign(p[0]) == fp.side, fp
        if fp.side:
            mirrored = face.points[face.labels.index(fp.mirror)]
            np.testing.assert_array_equal(mirrored * [-1, 1, 1], p)


def test_synth_track_moves_points_by_the_faps() -> None:
    face = load_face()
    track = synth_track(face, [{}, {53: 1024.0}], [(0, 0, 0)] * 2, [[0, 0, 0]] * 2)
    k = face.labels.index(FeaturePoint.parse("8.3"))
    moved = track.points[1] - track.points[0]
    np.testing.assert_allclose(moved[k], [50.0, 0.0, 0.0])  # one MW0 to the face's left
    assert np.count_nonzero(np.abs(moved) > 1e-12) == 1
