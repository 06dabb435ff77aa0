"""A face plays the FAP semantics in force: calibrated by default, standard one setting away."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from protocol.faps import Fapu
from protocol.feature_points import FeaturePoint
from protocol.semantics import fap_rows, shipped_semantics
from server.core.face import Face
from server.core.mesh import Mesh
from server.errors import MeshError

FP = FeaturePoint.parse


@pytest.fixture(scope="module")
def faces() -> dict[str, Face]:
    try:
        return {"calibrated": Face.demo(), "standard": Face.demo(semantics="standard")}
    except MeshError as exc:
        pytest.skip(str(exc))


def test_the_default_is_the_shipped_calibrated_semantics(faces: dict[str, Face]) -> None:
    assert faces["calibrated"].semantics is shipped_semantics()
    assert faces["standard"].semantics.is_standard


def test_the_fap_matrix_is_the_semantics_folded_with_the_faces_fapu(
    faces: dict[str, Face],
) -> None:
    face = faces["calibrated"]
    expected = fap_rows(face.semantics, face.feature_points, face.fapu, masks=face.weights.masks)
    np.testing.assert_allclose(face.operator.fap_matrix, expected, rtol=1e-6, atol=1e-9)
    # the compact operator carries the same matrix: a compact viewer plays the same semantics
    np.testing.assert_array_equal(face.compact_operator()["fap_matrix"], face.operator.fap_matrix)


def test_under_the_calibrated_semantics_one_fap_moves_many_points(
    faces: dict[str, Face],
) -> None:
    for name, moved in (("standard", 1), ("calibrated", 5)):
        face = faces[name]
        disp = face.operator.fp_displacements(face.fap_values({3: 500.0}))
        count = int(np.count_nonzero(np.linalg.norm(disp, axis=1) > 1e-6))
        # standard: 2.1 and the five chin points linked to it; calibrated: its own rows
        assert count >= moved, (name, count)
    chin = faces["calibrated"].feature_points.index(FP("2.1"))
    disp = faces["calibrated"].operator.fp_displacements(np.array([0, 0, 500.0] + [0] * 65))
    assert disp[chin, 1] < 0  # still "open jaw": the chin goes down


def test_the_linked_chin_points_take_the_calibrated_rows(faces: dict[str, Face]) -> None:
    face = faces["calibrated"]
    row = face.semantics.row_of(FP("2.11"))
    assert row is not None
    k = face.feature_points.index(FP("2.11"))
    got = face.operator.fap_matrix[3 * k : 3 * k + 3, 2]
    np.testing.assert_allclose(got, row[:, 2] * face.fapu[Fapu.MNS], rtol=1e-6)


def test_retargeting_scales_with_the_faces_fapu(faces: dict[str, Face]) -> None:
    demo = faces["calibrated"]
    big_mesh = Mesh(demo.mesh.vertices * 2.0, demo.mesh.faces, source="scaled demo")
    big_fdp = copy.deepcopy(demo.fdp)
    if big_fdp.head_pivot is not None:
        big_fdp.head_pivot = big_fdp.head_pivot * 2.0
    big_fdp.reference_points = {k: v * 2.0 for k, v in big_fdp.reference_points.items()}
    big = Face.from_parts(big_mesh, big_fdp)
    frame = {3: 400, 12: 100, 19: 300, 31: -200, 53: 60}
    np.testing.assert_allclose(big.deform(frame), 2.0 * demo.deform(frame), rtol=1e-5, atol=1e-6)


def test_the_standard_semantics_is_one_argument_away(faces: dict[str, Face]) -> None:
    std = Face.from_parts(faces["standard"].mesh, faces["standard"].fdp, semantics="standard")
    np.testing.assert_array_equal(std.deform({3: 300}), faces["standard"].deform({3: 300}))
    assert not np.allclose(faces["calibrated"].deform({3: 300}), std.deform({3: 300}))
