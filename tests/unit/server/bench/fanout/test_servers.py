"""The inputs of the fan-out benchmark: the demo's wire frames and the 10k-vertex face."""

from __future__ import annotations

from pathlib import Path

import msgpack
import numpy as np

from protocol.messages import FapMessage
from protocol.wire import decode
from server.bench.fanout.servers import demo_wire_frames, ten_k_face


def test_demo_wire_frames_are_valid_fap_messages() -> None:
    frames = demo_wire_frames(30)
    assert len(frames) == 30
    for n, wire in enumerate(frames):
        msg = decode(msgpack.packb(dict(wire, n=n, t=1.5), use_bin_type=True))
        assert isinstance(msg, FapMessage)
        assert msg.frame.number == n


def test_subdivided_face_keeps_the_demo_fdp(tmp_path: Path) -> None:
    from server.core.demo.face import demo_mesh
    from server.core.face import Face

    mesh_path, fdp_path, vertices = ten_k_face(tmp_path, vertices=2000)
    assert vertices == 2000
    face = Face.load(mesh_path, fdp_path)
    assert face.vertex_count == 2000
    demo = demo_mesh()
    # subdivision appends: the original vertices and the FDP's indices are untouched
    np.testing.assert_allclose(face.neutral[: len(demo.vertices)], demo.vertices, atol=1e-6)
    assert face.feature_point_vertex("2.1") < len(demo.vertices)
