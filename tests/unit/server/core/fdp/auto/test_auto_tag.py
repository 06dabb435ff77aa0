"""``fdp auto`` end to end with MediaPipe Face Mesh (skipped without the vision extra)."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.feature_points import FeaturePoint
from server.errors import FdpError


def test_the_demo_face_is_tagged_as_its_verified_fdp(detect) -> None:  # type: ignore[no-untyped-def]
    from server.core.demo.face import demo_fdp, demo_mesh
    from server.core.fdp.auto.landmarks import PRECISE
    from server.core.fdp.auto.pipeline import auto_tag

    mesh = demo_mesh()
    truth = demo_fdp(mesh)
    result = auto_tag(mesh, detect)
    precise = [fp for fp in truth.points if fp.label in PRECISE]
    v = mesh.vertices
    error = {
        fp.label: float(np.linalg.norm(v[result.points[fp]] - v[truth.points[fp].vertex]))
        / result.eye_distance
        for fp in precise
    }
    # most land on the exact vertex, the rest near it (vertex spacing ~0.05-0.1 IOD)
    assert sorted(error.values())[len(error) // 2] == 0.0, error
    assert max(error.values()) < 0.2, error  # 9.15 (subnasale, seen edge-on) is the worst
    assert result.symmetric
    assert all(0.0 <= c <= 1.0 for c in result.confidence.values())


def test_an_upside_down_face_is_tagged_the_right_way_up(detect) -> None:  # type: ignore[no-untyped-def]
    from protocol.rotations import axis_rotation
    from server.core.demo.face import demo_mesh
    from server.core.fdp.auto.pipeline import auto_tag

    mesh = demo_mesh()
    mesh.vertices = mesh.vertices @ axis_rotation(2, np.pi).T
    result = auto_tag(mesh, detect)
    assert result.frame[1][1] < -0.9  # the face's up is the mesh's -y
    chin, brow = (
        mesh.vertices[result.points[FeaturePoint(2, 1)]],
        mesh.vertices[result.points[FeaturePoint(4, 1)]],
    )
    assert chin[1] > brow[1]


def test_a_mesh_with_no_face_is_refused_with_one_clear_message(detect) -> None:  # type: ignore[no-untyped-def]
    import trimesh

    from server.core.fdp.auto.pipeline import auto_tag
    from server.core.mesh import Mesh

    ball = trimesh.creation.icosphere(3)
    mesh = Mesh(np.asarray(ball.vertices), np.asarray(ball.faces))
    with pytest.raises(FdpError, match="face"):
        auto_tag(mesh, detect)


def test_a_closed_face_is_opened_without_damage_or_said_to_be_closed(detect) -> None:  # type: ignore[no-untyped-def]
    from server.core.demo.face import canonical_mesh
    from server.core.fdp.auto.output import auto_fdp
    from server.core.fdp.auto.pipeline import auto_tag
    from server.core.fdp.check import check_fdp

    mesh = canonical_mesh()
    out = auto_fdp(mesh, auto_tag(mesh, detect), "canonical.obj")
    for name in ("mouth", "left eye", "right eye"):
        if name in out.opened:
            assert out.mesh is not None
            # nothing cut into the lips or lids: every vertex keeps its faces (a cut mouth
            # appends the lip line's copies after them)
            assert set(range(mesh.vertex_count)) <= set(out.mesh.used_vertices().tolist())
            np.testing.assert_array_equal(out.mesh.vertices[: mesh.vertex_count], mesh.vertices)
        else:
            assert any(f"the {name} is closed" in note for note in out.notes), out.notes
    if out.mesh is not None and len(out.opened) == 3:
        assert not [f for f in check_fdp(out.mesh, out.raw) if f.code == "closed"]
    assert out.raw.auto is not None
    assert out.raw.auto["eyeballs"] == "none"
    assert all(p.confidence is not None for p in out.raw.points if p.vertex is not None)


def test_eyeballs_in_the_sockets_become_rigid_parts_the_gaze_turns(detect) -> None:  # type: ignore[no-untyped-def]
    import trimesh

    from server.core.demo.face import LEFT_EYE_RING, RIGHT_EYE_RING, demo_mesh
    from server.core.face import Face
    from server.core.fdp.auto.output import auto_fdp
    from server.core.fdp.auto.pipeline import auto_tag
    from server.core.fdp.model import resolve_fdp
    from server.core.mesh import Mesh

    face = demo_mesh()
    ball = trimesh.creation.icosphere(2, radius=1.2)
    parts_v, parts_f, ranges = [face.vertices], [face.faces], {}
    offset = face.vertex_count
    for name, ring in (("left_eye", LEFT_EYE_RING), ("right_eye", RIGHT_EYE_RING)):
        centre = face.vertices[list(ring)].mean(axis=0) - [0.0, 0.0, 0.9]
        parts_v.append(np.asarray(ball.vertices) + centre)
        parts_f.append(np.asarray(ball.faces) + offset)
        ranges[name] = (offset, offset + len(ball.vertices))
        offset += len(ball.vertices)
    mesh = Mesh(np.concatenate(parts_v), np.concatenate(parts_f))
    out = auto_fdp(mesh, auto_tag(mesh, detect), "head.obj")
    assert out.raw.auto is not None
    assert out.raw.auto["eyeballs"] == ["left_eye", "right_eye"]
    parts = {p.name: p for p in out.raw.rigid_parts}
    pupils = {p.fp.label: p for p in out.raw.points if p.fp.label in ("3.5", "3.6")}
    for name, pupil in (("left_eye", "3.5"), ("right_eye", "3.6")):
        lo, hi = ranges[name]
        assert sorted(parts[name].vertices or []) == list(range(lo, hi))
        vertex = pupils[pupil].vertex
        assert vertex is not None
        assert lo <= vertex < hi
        # the pupil is the ball's front-most vertex
        assert mesh.vertices[vertex, 2] == mesh.vertices[lo:hi, 2].max()
    built = Face.from_parts(mesh, resolve_fdp(out.raw, mesh, strict=False))
    d = built.deform({23: 200_000.0})  # the left eyeball turns; the skin does not
    lo, hi = ranges["left_eye"]
    assert np.linalg.norm(d[lo:hi], axis=1).max() > 0.1
    assert np.abs(d[: face.vertex_count]).max() == 0
