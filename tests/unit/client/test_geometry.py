"""The neutral geometry document a viewer downloads: binary or lists, checked before use."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from client.errors import ConnectError
from client.geometry import parse_geometry

SQUARE = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
TRIANGLES = np.array([[0, 1, 2], [0, 2, 3]], np.uint32)


def test_the_servers_binary_form_and_json_lists_give_the_same_mesh() -> None:
    binary = parse_geometry(
        "m", {"positions": SQUARE.astype("<f4").tobytes(), "indices": TRIANGLES.tobytes()}
    )
    lists = parse_geometry("m", {"vertices": SQUARE.tolist(), "faces": TRIANGLES.tolist()})
    flat = parse_geometry(
        "m", {"positions": SQUARE.ravel().tolist(), "triangles": TRIANGLES.ravel().tolist()}
    )
    for geometry in (binary, lists, flat):
        assert geometry.mesh == "m"
        np.testing.assert_array_equal(geometry.vertices, SQUARE)
        np.testing.assert_array_equal(geometry.triangles, TRIANGLES)
        assert geometry.vertices.dtype == np.float32
        assert geometry.triangles.dtype == np.int32


@pytest.mark.parametrize(
    ("document", "what"),
    [
        ([], "not a map"),
        ({"positions": SQUARE.tolist()}, "lacks positions/indices"),
        ({"positions": [[0, 0]], "indices": [[0, 0, 0]]}, r"must be \(N, 3\)"),
        ({"positions": SQUARE.tolist(), "indices": [[0, 1, 4]]}, "outside 0..V-1"),
        ({"positions": [[0, 0, float("nan")]], "indices": []}, "non-finite"),
        ({"positions": b"\x00" * 13, "indices": []}, "whole number of rows"),
    ],
)
def test_a_document_a_viewer_cannot_draw_is_refused(document: Any, what: str) -> None:
    with pytest.raises(ConnectError, match=what):
        parse_geometry("m", document)


def test_corner_uvs_are_read_per_triangle_corner_and_checked() -> None:
    corners = np.arange(12, dtype="<f4") / 12
    doc = {"positions": SQUARE.astype("<f4").tobytes(), "indices": TRIANGLES.tobytes()}
    geometry = parse_geometry("m", {**doc, "corner_uvs": corners.tobytes()})
    assert geometry.corner_uvs is not None
    np.testing.assert_array_equal(geometry.corner_uvs, corners.reshape(2, 3, 2))
    assert geometry.texture is None  # the image is fetched apart (fetch_geometry_sync)
    assert parse_geometry("m", doc).corner_uvs is None
    with pytest.raises(ConnectError, match="4 finite corner UVs for 6 triangle corners"):
        parse_geometry("m", {**doc, "corner_uvs": corners[:8].tobytes()})


def test_a_texture_that_is_no_image_is_refused() -> None:
    from client.geometry import decode_texture

    with pytest.raises(ConnectError, match="not an image"):
        decode_texture("m", b"not a png")
