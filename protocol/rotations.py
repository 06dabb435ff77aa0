"""The rotation convention both ends share: rigid parts and head pose turn the same way on the
server (deltas), in compact viewers (which deform themselves) and in the tracker (which turns
head pose into FAPs 48–50)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray


def axis_rotation(axis: int, angle: float) -> NDArray[np.float64]:
    """(3, 3) rotation by ``angle`` rad about x/y/z (``axis`` 0/1/2), right-hand rule."""
    c, s = math.cos(angle), math.sin(angle)
    if axis == 0:
        rows = ((1.0, 0.0, 0.0), (0.0, c, -s), (0.0, s, c))
    elif axis == 1:
        rows = ((c, 0.0, s), (0.0, 1.0, 0.0), (-s, 0.0, c))
    else:
        rows = ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))
    return np.array(rows, dtype=np.float64)
