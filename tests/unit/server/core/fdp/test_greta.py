"""The old-Greta *_FDPs.txt importer on Greta's own heads and on minimal files: refs over
coordinates, placeholders, errors naming the line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from protocol.feature_points import fp
from server.core.fdp.formats import parse_fdp_file
from server.core.fdp.greta import parse_greta
from server.core.fdp.model import load_fdp
from server.core.mesh import Mesh, load_mesh
from server.errors import FdpError
from tests.support.paths import SAMPLES


@pytest.fixture(scope="module")
def greta_head() -> Mesh:
    return load_mesh(SAMPLES / "greta/greta_head.obj")


def test_greta_head_resolves_through_refs(greta_head: Mesh) -> None:
    fdp = load_fdp(SAMPLES / "greta/greta_FDPs.txt", greta_head)
    v = greta_head.vertices
    # 0-based refs = trimesh indices with maintain_order
    assert fdp.points[fp("2.1")].vertex == 2147
    assert fdp.points[fp("2.4")].vertex == 11
    assert v[11][0] == pytest.approx(5.09, abs=0.01)  # left at +x
    # from group 8 on the written coordinates are two rows off: the refs win
    assert fdp.points[fp("8.1")].vertex == 2123
    assert v[2123][0] == pytest.approx(0.0, abs=1e-6)  # 8.1 is on the midline...
    assert v[2123][1] > v[fdp.points[fp("8.2")].vertex][1]  # ...and above 8.2
    assert fdp.points[fp("8.3")].vertex == 9
    assert v[9][0] > 6.0
    assert fdp.points[fp("9.3")].vertex == 2159
    assert v[2159][2] == pytest.approx(v[greta_head.used_vertices()][:, 2].max(), abs=0.5)
    # 9.4-9.15 repeat vertex 2159: placeholders, skipped with warnings
    assert not any(k.group == 9 and k.index > 3 for k in fdp.points)
    assert sum("placeholder skipped" in w for w in fdp.warnings) == 12
    # #-1 rows (eyebrows, tongue) are snapped, with the distance kept
    brow = fdp.points[fp("4.1")]
    assert brow.snapped_distance is not None
    assert 0 < brow.snapped_distance < 0.5
    tongue = fdp.points[fp("6.2")].snapped_distance
    assert tongue is not None
    assert tongue > 5  # no tongue in this head
    # every left point at +x, mirrored twin at -x
    for key, p in fdp.points.items():
        if key.side:
            assert np.sign(v[p.vertex][0]) == key.side, key
    assert fdp.head_pivot_estimated  # no 7.1 in the file


def test_greta_girl_all_groups(realdata: Path) -> None:
    raw = parse_fdp_file(realdata / "fdp/greta_cpp/girl_FDPs.txt")
    assert raw.format == "greta"
    labels = {p.fp for p in raw.points}
    assert fp("11.6") not in labels  # placeholder vertex 0
    assert fp("3.5") not in labels  # repeats 3.3's vertex
    assert fp("10.10") in labels
    assert len(raw.points) + sum("skipped" in w for w in raw.warnings) == 84
    left = next(p for p in raw.points if p.fp == fp("2.4"))
    assert left.vertex == 4723


def test_greta_syntax_quirks() -> None:
    text = (
        "#START\nGROUP 2 2\nGROUP 4 2\nEND\n#GROUP 2\n0.0 -1.0 0.0 #5\n0 0 0 #0\n"
        "#GROUP 4\n0.3, 1.0, 0.1 #-1\n0 0 0 #-1\n"
    )
    raw = parse_greta(text, "g.txt")
    assert [(p.fp.label, p.vertex, p.position) for p in raw.points] == [
        ("2.1", 5, None),
        ("4.1", None, (0.3, 1.0, 0.1)),
    ]
    assert len(raw.warnings) == 2


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ("GROUP 2 1\n", r"g\.txt:1: expected '#START'"),
        ("#START\nGROUP 2 1\n", r"missing 'END'"),
        ("#START\nGROUPS 2\nEND\n", r"g\.txt:2: expected 'GROUP <g> <count>'"),
        ("#START\nGROUP 2 1\nEND\n#GROUP 2\n1 2 #3\n", r"g\.txt:5: expected 'x y z #vertex'"),
        ("#START\nGROUP 2 1\nEND\n#GROUP 2\n1 2 3 #3\n1 2 3 #4\n", r"g\.txt:6: group 2 has more"),
        ("#START\nGROUP 2 1\nEND\n#GROUP 3\n1 2 3 #3\n", r"g\.txt:4: section #GROUP 3 is not"),
        ("#START\nGROUP 2 1\nEND\n#GROUP 2\nnan 2 3 #-1\n", r"g\.txt:5: coordinate out of range"),
    ],
)
def test_greta_errors(text: str, pattern: str) -> None:
    with pytest.raises(FdpError, match=pattern):
        parse_greta(text, "g.txt")


def test_greta_vertex_out_of_range_names_line(greta_head: Mesh, tmp_path: Path) -> None:
    path = tmp_path / "bad_FDPs.txt"
    path.write_text("#START\nGROUP 2 1\nEND\n#GROUP 2\n0 0 0 #99999\n")
    with pytest.raises(FdpError, match=r"bad_FDPs\.txt: line 5 \(FP 2\.1\): vertex 99999 is out"):
        load_fdp(path, greta_head)


def test_greta_group_count_beyond_the_conversion_limit_is_an_fdp_error(tmp_path: Path) -> None:
    path = tmp_path / "g_FDPs.txt"
    path.write_text(f"#START\nGROUP 2 {'9' * 5000}\nEND\n", encoding="utf-8")
    with pytest.raises(FdpError, match=":2: expected 'GROUP"):
        parse_fdp_file(path)
