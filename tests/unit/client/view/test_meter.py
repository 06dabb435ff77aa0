"""What a view counts: the rate over a wall-clock step, and frames drawn only on their own face."""

from __future__ import annotations

import numpy as np
import pytest

from client.errors import ClientError
from client.geometry import Geometry
from client.view.meter import RateMeter, face_changed, pose
from client.viewer import ViewerUpdate


def test_pose_refuses_deltas_of_another_face() -> None:
    vertices = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]  # a square of 4: face A
    geometry = Geometry("A", np.array(vertices, np.float32), np.array([[0, 1, 2]], np.int32))
    update = ViewerUpdate(1, np.zeros((5, 3), np.float32), None, None, 0.0, 10, mesh="B")
    assert face_changed(geometry, update)
    with pytest.raises(ClientError, match="5 vertices"):
        pose(geometry, update)
    same = ViewerUpdate(2, np.zeros((4, 3), np.float32), None, None, 0.0, 10, mesh="A")
    assert not face_changed(geometry, same)


def test_the_rate_survives_a_wall_clock_step() -> None:
    meter = RateMeter(window=2.0)
    for i in range(60):
        wall = 1000.0 + i / 30 - (5.0 if i >= 30 else 0.0)  # NTP steps the clock back 5 s
        meter.add(ViewerUpdate(i, None, None, None, wall, 10, received_mono=50.0 + i / 30))
    assert meter.fps == pytest.approx(30.0)
