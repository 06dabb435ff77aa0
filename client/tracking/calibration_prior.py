"""What a calibrated FAP semantics may be: the structure the fit is held to (docs/TRACKING.md
§11.1).

A calibrated semantics gives every FAP a 3-D motion of many feature points. Left free, a fit on a
few takes learns coincidences (a hand over the mouth, a laugh that always comes with a head
tilt). So each FAP may move only the points of the **zones** its family acts on, and only on its
own side of the face (a left FAP moves left and midline points), and the fit is mirror-symmetric.
The zones keep the mouth-opening invariant by construction: the jaw and lower-lip FAPs (3, 5, 10,
11, 14-16, 18, 52, 57, 58) never move an upper-lip, nose or eye point.

Mirroring: the canonical face is mirror-symmetric (landmark v ↔ its image at −x), so is the
demo face's W, and so is the standard semantics: FAP n's mirror m(n) is the FAP that moves the
mirrored point along the same axis, with parity π(n) = ±1 (−1 for shift_jaw and bend_nose,
which move a midline point sideways): ``coef[m(p), a, m(n)] = ρ_a π(n) coef[p, a, n]`` with
ρ = (−1, 1, 1).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from client.errors import TrackingError
from protocol.faps import FAPS, NUM_FAPS
from protocol.feature_points import FeaturePoint
from protocol.semantics import standard_semantics

Array = NDArray[np.float64]

ZONES: dict[str, tuple[str, ...]] = {
    "chin": ("2.1", "2.10"),
    "jaw": ("2.11", "2.12", "2.13", "2.14"),
    "lower_lip": ("2.3", "2.8", "2.9", "8.2", "8.7", "8.8"),
    "upper_lip": ("2.2", "2.6", "2.7", "8.1", "8.5", "8.6", "8.9", "8.10"),
    "corners": ("2.4", "2.5", "8.3", "8.4"),
    "cheeks": ("5.1", "5.2", "5.3", "5.4"),
    "nose": ("9.1", "9.2", "9.3", "9.4", "9.5", "9.6", "9.7", "9.12", "9.13", "9.14", "9.15"),
    "eyes": ("3.1", "3.2", "3.3", "3.4", "3.7", "3.8", "3.9", "3.10", "3.11", "3.12", "3.13",
             "3.14"),
    "brows": ("4.1", "4.2", "4.3", "4.4", "4.5", "4.6"),
    "forehead": ("11.1", "11.2", "11.3"),
}  # fmt: skip
"""Feature points by the part of the face they are on."""

FAMILIES: tuple[tuple[tuple[int, ...], tuple[str, ...]], ...] = (
    ((3, 14, 15, 18), ("chin", "jaw", "lower_lip", "corners")),
    ((5, 10, 11, 16, 52, 57, 58), ("lower_lip", "corners", "chin")),
    ((4, 8, 9, 17, 51, 55, 56), ("upper_lip", "corners", "nose")),
    ((6, 7, 12, 13, 53, 54, 59, 60),
     ("corners", "upper_lip", "lower_lip", "cheeks", "nose", "chin")),
    ((19, 20, 21, 22), ("eyes",)),
    ((31, 32, 33, 34, 35, 36, 37, 38), ("brows", "forehead", "eyes")),
    ((39, 40, 41, 42), ("cheeks", "eyes", "corners", "nose")),
    ((61, 62, 63, 64), ("nose", "upper_lip", "cheeks")),
)  # fmt: skip
"""FAPs (by family) and the zones each may move: jaw, lower lip, upper lip, lip corners,
eyelids, brows, cheeks, nose. FAPs of no family (eyeballs, tongue, ears) keep the standard
rows."""


def support(points: Sequence[FeaturePoint]) -> NDArray[np.bool_]:
    """(P, 68) bool: the FAPs that may move each of ``points`` (module doc)."""
    zone_of = {FeaturePoint.parse(p): z for z, labels in ZONES.items() for p in labels}
    out = np.zeros((len(points), NUM_FAPS), dtype=np.bool_)
    for numbers, zones in FAMILIES:
        for n in numbers:
            own = FAPS[n - 1].feature_point
            assert own is not None
            for i, p in enumerate(points):
                if zone_of.get(p) in zones and (own.side == 0 or p.side in (0, own.side)):
                    out[i, n - 1] = True
    return out


def point_mirror(points: Sequence[FeaturePoint]) -> NDArray[np.int64]:
    """(P,) index in ``points`` of each point's mirror image (TrackingError if one is absent)."""
    pos = {p: i for i, p in enumerate(points)}
    missing = [str(p.mirror) for p in points if p.mirror not in pos]
    if missing:
        raise TrackingError(f"the calibration needs the mirror points {', '.join(missing)}")
    return np.array([pos[p.mirror] for p in points], dtype=np.int64)


RHO = np.array([-1.0, 1.0, 1.0])
"""How a displacement's axes change in a mirror image (x -> −x)."""


def fap_mirror() -> tuple[NDArray[np.int64], Array]:
    """(68,) each FAP's mirror FAP (0-based; itself for those of no translation) and (68,)
    its parity (module doc), from the standard semantics."""
    std = standard_semantics()
    mirror = np.arange(NUM_FAPS, dtype=np.int64)
    parity = np.ones(NUM_FAPS)
    for f in FAPS:
        point = f.feature_point
        if point is None or f.axis is None or point not in std.points:
            continue
        row = std.row_of(point)
        assert row is not None
        a = int(f.axis)
        twin = std.row_of(point.mirror)
        assert twin is not None
        candidates = [m for m in range(NUM_FAPS) if twin[a, m] != 0 and FAPS[m].axis == f.axis]
        if len(candidates) != 1:
            continue
        m = candidates[0]
        mirror[f.index] = m
        parity[f.index] = twin[a, m] / (RHO[a] * row[a, f.index])
    return mirror, parity


def mirrored(coef: Array, points: Sequence[FeaturePoint]) -> Array:
    """(P, 3, 68) the mirror image of a semantics' coefficients over ``points``."""
    pm = point_mirror(points)
    fm, parity = fap_mirror()
    out = np.zeros_like(coef)
    signed = coef * RHO[None, :, None] * parity[None, None, :]
    out[pm[:, None], :, fm[None, :]] = signed.transpose(0, 2, 1)
    return out
