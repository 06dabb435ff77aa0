"""Track readers (C3D, MediaPipe, OpenFace) and the real tracks -> plausible FAPs."""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from client.errors import TrackingError
from client.tracking.headmotion import METHODS, Method
from client.tracking.pipeline import track_faps
from client.tracking.sources import (
    LandmarkMap,
    MarkerMap,
    read_c3d,
    read_mediapipe,
    read_openface,
    read_track,
    shipped_map,
)
from protocol.faps import AU_RADIANS, fap
from protocol.feature_points import FeaturePoint
from protocol.frame import FapFrame
from tests.support.paths import ROOT
from tests.support.tracking import load_face, random_motion, synth_track

FP = FeaturePoint.parse


def _values(frames: Sequence[FapFrame]) -> NDArray[np.float64]:
    return np.array([f.values for f in frames], dtype=np.float64)


# -- MediaPipe ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def mediapipe_npz(realdata: Path) -> Path:
    return realdata / "tracks" / "single_face_mediapipe478.npz"


def _raw_mediapipe(path: Path) -> tuple[NDArray[np.float64], float]:
    with np.load(path, allow_pickle=False) as npz:
        return np.asarray(npz["landmarks"], dtype=np.float64), float(npz["height"])


@pytest.mark.parametrize("method", METHODS)
def test_mediapipe_track_opens_the_mouth_where_the_lips_part(
    mediapipe_npz: Path, method: Method
) -> None:
    lm, height = _raw_mediapipe(mediapipe_npz)
    gap = (lm[:, 14, 1] - lm[:, 13, 1]) * height  # inner lips, image pixels (y down)
    open_, closed = gap > 10.0, gap < 1.0
    assert open_.sum() > 30
    assert closed.sum() > 10
    result = track_faps(read_mediapipe(mediapipe_npz), method=method, fit="direct")
    v = _values(result.frames)
    mns = result.summary.fapu0[fap(4).fapu] / 1024.0
    # lip gap change in pixels from FAPs 4 (2.2 down) and 5 (2.3 up)
    opening = -(v[:, 3] + v[:, 4]) * mns
    assert np.median(opening[open_]) > 10.0
    assert np.median(np.abs(opening[closed])) < 1.5
    assert np.mean(v[open_, 4] < -100) > 0.9  # raise_b_midlip negative: lower lip lowered
    assert np.mean(v[open_, 51] < -50) > 0.9  # raise_b_midlip_o
    assert np.mean(v[open_, 52] > 100) > 0.9  # lip corners stretched (a wide smile)
    assert np.all(v[:, 2] >= 0)  # open_jaw is unidirectional
    assert result.summary.neutral in np.flatnonzero(closed)


@pytest.mark.parametrize("method", METHODS)
def test_mediapipe_track_blinks_where_the_eyes_close(mediapipe_npz: Path, method: Method) -> None:
    lm, height = _raw_mediapipe(mediapipe_npz)
    aperture_l = (lm[:, 374, 1] - lm[:, 386, 1]) * height
    aperture_r = (lm[:, 145, 1] - lm[:, 159, 1]) * height
    blink = int(np.argmin(aperture_l + aperture_r))
    v = _values(track_faps(read_mediapipe(mediapipe_npz), method=method).frames)
    for col in (18, 19):  # FAP 19 close_t_l_eyelid, FAP 20 close_t_r_eyelid
        assert abs(int(np.argmax(v[:, col])) - blink) <= 1
        assert v[blink, col] > 400
        assert v[blink, col] - np.median(v[:, col]) > 300


def test_mediapipe_frames_without_a_face_hold_and_are_reported(
    mediapipe_npz: Path, tmp_path: Path
) -> None:
    with np.load(mediapipe_npz, allow_pickle=False) as npz:
        data = {k: npz[k] for k in npz.files}
    data["landmarks"] = data["landmarks"].copy()
    data["landmarks"][40:43] = np.nan
    path = tmp_path / "gaps.npz"
    np.savez(path, **data)
    result = track_faps(read_mediapipe(path))
    assert len(result.frames) == 72
    assert result.summary.no_face == [40, 41, 42]
    for f in (40, 41, 42):
        np.testing.assert_array_equal(result.frames[f].values, result.frames[39].values)
        assert result.frames[f].timestamp == pytest.approx(f / 30.0)
    assert any("40-42" in line for line in result.summary.lines())


def test_mediapipe_468_landmarks_fall_back_to_eye_corner_pupils(
    mediapipe_npz: Path, tmp_path: Path
) -> None:
    with np.load(mediapipe_npz, allow_pickle=False) as npz:
        data = {k: npz[k] for k in npz.files}
    data["landmarks"] = data["landmarks"][:, :468]
    path = tmp_path / "no_iris.npz"
    np.savez(path, **data)
    track = read_mediapipe(path)
    assert FP("3.5") not in track.labels
    assert any("3.5" in n for n in track.notes)
    result = track_faps(track)
    assert any("pupils" in n for n in result.summary.notes)


def test_mediapipe_reader_rejects_bad_files(tmp_path: Path) -> None:
    bad = tmp_path / "bad.npz"
    np.savez(bad, landmarks=np.zeros((2, 10, 3)), fps=30.0, width=640, height=360)
    with pytest.raises(TrackingError, match="468"):
        read_mediapipe(bad)
    missing = tmp_path / "missing.npz"
    np.savez(missing, landmarks=np.zeros((2, 478, 3)))
    with pytest.raises(TrackingError, match="missing"):
        read_mediapipe(missing)
    text = tmp_path / "text.npz"
    text.write_text("not a zip")
    with pytest.raises(TrackingError, match=r"text\.npz"):
        read_mediapipe(text)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(missing.read_bytes()[:200])
    with pytest.raises(TrackingError, match=r"truncated\.npz"):
        read_mediapipe(truncated)


# -- the shipped MediaPipe map, checked against the canonical mesh ------------------------------


def _canonical_vertices(realdata: Path) -> NDArray[np.float64]:
    obj = realdata / "meshes" / "mediapipe_canonical_face" / "canonical_face_model.obj"
    rows = [ln.split()[1:4] for ln in obj.read_text().splitlines() if ln.startswith("v ")]
    return np.array(rows, dtype=np.float64)


def test_shipped_mediapipe_map_sides_and_order_match_the_canonical_face(realdata: Path) -> None:
    verts = _canonical_vertices(realdata)
    assert verts.shape == (468, 3)
    groups = json.loads(
        (realdata / "meshes" / "mediapipe_canonical_face" / "landmark_groups.json").read_text()
    )["groups"]
    lips = set(groups["FACEMESH_LIPS"]["vertices"])
    lmap = shipped_map("mediapipe")
    pos: dict[FeaturePoint, NDArray[np.float64]] = {}
    for fp, idx in lmap.points.items():
        if max(idx) >= 468:  # iris centres: tracked only with refine_landmarks
            assert fp in (FP("3.5"), FP("3.6"))
            continue
        p = verts[list(idx)].mean(axis=0)
        pos[fp] = p
        if fp.side == 0:
            assert abs(p[0]) < 1e-3, fp
        else:
            assert np.sign(p[0]) == fp.side, f"{fp} ({fp.description}) at x={p[0]}"
            mirror = verts[list(lmap.points[fp.mirror])].mean(axis=0)
            np.testing.assert_allclose(mirror * [-1, 1, 1], p, atol=0.05)
        if fp.group == 8 or (fp.group == 2 and 2 <= fp.index <= 9):
            assert set(idx) <= lips, fp
    y = {fp: p[1] for fp, p in pos.items()}
    assert y[FP("3.1")] > y[FP("3.3")]
    assert y[FP("3.2")] > y[FP("3.4")]
    assert y[FP("8.1")] > y[FP("2.2")] >= y[FP("2.3")] > y[FP("8.2")] > y[FP("2.1")]
    assert y[FP("4.3")] > y[FP("3.1")] > y[FP("9.15")] > y[FP("8.1")]
    assert y[FP("11.1")] == max(y.values())


def test_shipped_mediapipe_map_agrees_with_the_demo_face_fdp() -> None:
    fdp = ROOT / "server" / "core" / "demo" / "data" / "demo_face.fdp.json"
    points = json.loads(fdp.read_text())["points"]
    lmap = shipped_map("mediapipe")
    for label, entry in points.items():
        if "vertex" in entry:
            assert lmap.points[FP(label)] == (entry["vertex"],), label


def test_landmark_map_files_and_errors(tmp_path: Path) -> None:
    tsv = tmp_path / "m.tsv"
    tsv.write_text("fp\tindex\n2.1\t152\n3.1\t43+44\nhead\t1+2+3\n")
    lm = LandmarkMap.load(tsv)
    assert lm.points == {FP("2.1"): (152,), FP("3.1"): (43, 44)}
    assert lm.head == (1, 2, 3)
    js = tmp_path / "m.json"
    js.write_text(json.dumps({"markers": {"152": "2.1"}, "head": ["10", "151"]}))
    assert LandmarkMap.load(js).head == (10, 151)
    tsv.write_text("fp\tindex\n2.1\t152\n2.1\t153\n")
    with pytest.raises(TrackingError, match=r"m\.tsv:3: FP 2\.1 is mapped twice"):
        LandmarkMap.load(tsv)
    tsv.write_text("fp\tindex\n2.99\t1\n")
    with pytest.raises(TrackingError, match=r"m\.tsv:2"):
        LandmarkMap.load(tsv)
    tsv.write_text("fp\tindex\n2.1\tchin\n")
    with pytest.raises(TrackingError, match="43\\+44"):
        LandmarkMap.load(tsv)


# -- OpenFace ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def openface_csv(realdata: Path) -> Path:
    return realdata / "tracks" / "OpenFace_Test.csv"


def _openface_columns(path: Path) -> dict[str, NDArray[np.float64]]:
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    head = [h.strip() for h in rows[0]]
    data = np.array(rows[1:], dtype=np.float64)
    return {h: data[:, i] for i, h in enumerate(head)}


def test_openface_axes_put_the_faces_left_at_plus_x(openface_csv: Path) -> None:
    track = read_openface(openface_csv)
    pts = dict(zip(track.labels, track.points[0], strict=True))
    assert pts[FP("3.7")][0] > pts[FP("3.12")][0]  # left eye outer corner on +x
    assert pts[FP("8.3")][0] > pts[FP("8.4")][0]
    assert pts[FP("3.1")][1] > pts[FP("8.1")][1] > pts[FP("2.1")][1]  # +y up
    assert pts[FP("9.3")][2] > pts[FP("3.7")][2]  # nose tip towards the camera: +z


@pytest.mark.parametrize("method", METHODS)
def test_openface_track_blinks_where_the_eyes_close(openface_csv: Path, method: Method) -> None:
    cols = _openface_columns(openface_csv)
    pairs = ((43, 47), (44, 46), (37, 41), (38, 40))  # (upper, lower) lid points
    aperture = np.sum([cols[f"Y_{lo}"] - cols[f"Y_{up}"] for up, lo in pairs], axis=0)  # y down
    result = track_faps(read_openface(openface_csv), method=method)
    v = _values(result.frames)
    blinks = [41, 54]  # AU45 (blink) peaks of this clip; also aperture minima
    for b in blinks:
        window = slice(b - 3, b + 4)
        assert aperture[b] <= aperture[window].min() + 0.1
        for col in (18, 19):  # FAPs 19, 20: upper lids down
            assert v[b, col] > 50
            assert v[b, col] - np.median(v[:, col]) > 40
    # the mouth stays closed in this clip (lip gap within +-1.5 mm): little lip motion
    mns = result.summary.fapu0[fap(4).fapu] / 1024.0
    assert np.percentile(np.abs(v[:, 3] + v[:, 4]) * mns, 90) < 3.0
    assert result.summary.head_rms < 0.5  # mm: the chosen head points are nearly rigid
    assert np.degrees(np.abs(v[:, 48]).max() * AU_RADIANS) > 2.0  # the head turns


def test_openface_failed_frames_hold_and_are_reported(openface_csv: Path, tmp_path: Path) -> None:
    with openface_csv.open(newline="") as fh:
        rows = list(csv.reader(fh))
    head = [h.strip() for h in rows[0]]
    success = head.index("success")
    for r in rows[6:8]:  # frames 5 and 6
        r[success] = "0"
    path = tmp_path / "failed.csv"
    with path.open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    result = track_faps(read_openface(path), neutral=0)
    assert result.summary.no_face == [5, 6]
    np.testing.assert_array_equal(result.frames[6].values, result.frames[4].values)


def test_openface_reader_errors(tmp_path: Path) -> None:
    p = tmp_path / "x.csv"
    p.write_text("frame, timestamp, success\n1, 0, 1\n")
    with pytest.raises(TrackingError, match="X_0"):
        read_openface(p)
    with pytest.raises(TrackingError, match=r"cannot read"):
        read_openface(tmp_path / "absent.csv")


# -- C3D -----------------------------------------------------------------------------------------


def test_real_c3d_without_markers_is_a_clear_error(realdata: Path, tmp_path: Path) -> None:
    path = realdata / "c3d" / "LeftFoot-marche01.c3d"
    mm = MarkerMap.from_json({"markers": {"A": "8.3"}, "head": ["A", "B", "C"]})
    with pytest.raises(TrackingError, match="no marker points"):
        read_c3d(path, mm)


# Lab frame of a Vicon-style room: z up, the performer faces the lab's -y. Columns: the face's
# +x (left), +y (up), +z (out) in lab coordinates.
LAB = np.column_stack([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def test_lab_frame_is_a_rotation_with_z_up() -> None:
    np.testing.assert_allclose(LAB @ LAB.T, np.eye(3))
    assert np.linalg.det(LAB) == pytest.approx(1.0)
    np.testing.assert_allclose(LAB @ [0, 1, 0], [0, 0, 1])


def _marker_name(fp: FeaturePoint) -> str:
    return f"FP{fp.group}_{fp.index}"


def _write_c3d(path: Path, labels: list[str], points: NDArray[np.float64], rate: float) -> None:
    import ezc3d

    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = tuple(labels)
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    data = np.ones((4, len(labels), points.shape[0]))
    data[:3] = np.transpose(points, (2, 1, 0))
    c3d["data"]["points"] = data
    c3d.write(str(path))


@pytest.fixture
def synthetic_c3d(
    tmp_path: Path,
) -> tuple[Path, Path, list[dict[int, float]], list[tuple[float, float, float]]]:
    face = load_face(outer_lip_only=True)
    rng = np.random.default_rng(2)
    frames = 12
    faps: list[dict[int, float]] = [{}]
    for _ in range(frames - 1):
        faps.append(
            {
                3: float(rng.uniform(0, 400)),
                53: float(rng.uniform(-100, 100)),
                19: float(rng.uniform(-50, 500)),
                31: float(rng.uniform(-100, 100)),
            }
        )
    angles, shifts = random_motion(rng, frames)
    track = synth_track(face, faps, angles, shifts, capture=LAB)
    names = [f"Subj:{_marker_name(fp)}" for fp in face.labels] + [
        f"Subj:{h}" for h in face.head_names
    ]
    pts = np.concatenate([track.points, track.head], axis=1)
    k = face.labels.index(FP("8.3"))
    pts[4:6, k] = np.nan  # a gap in the lip-corner marker
    pts[7, k] = 0.0  # a Vicon-style gap: all-zero coordinates
    h0 = len(face.labels)
    pts[9, h0 : h0 + 2] = np.nan  # only 2 head markers left in frame 9
    c3d_path = tmp_path / "take.c3d"
    _write_c3d(c3d_path, names, pts, 100.0)
    map_path = tmp_path / "map.json"
    map_path.write_text(
        json.dumps(
            {
                "markers": {_marker_name(fp): str(fp) for fp in face.labels},
                "head": list(face.head_names),
                "units": "mm",
                "up": "+z",
            }
        )
    )
    return c3d_path, map_path, faps, angles


def test_synthetic_c3d_full_path(
    synthetic_c3d: tuple[Path, Path, list[dict[int, float]], list[tuple[float, float, float]]],
) -> None:
    c3d_path, map_path, faps, angles = synthetic_c3d
    track = read_track("c3d", c3d_path, map_path)
    assert track.fps == 100.0
    assert track.units == "mm"
    assert np.isnan(track.points[7, track.labels.index(FP("8.3"))]).all()
    result = track_faps(track, neutral=0, fit="direct")
    s = result.summary
    assert s.points_held == {FP("8.3"): 3}
    assert list(s.head_held) == [9]
    assert "only 2 head markers" in s.head_held[9]
    v = _values(result.frames)
    for f, known in enumerate(faps):
        if f == 9:  # head pose held from frame 8: its FAPs are not expected to match
            continue
        for n, value in known.items():
            if n == 53 and f in (4, 5, 7):  # 8.3 lost: FAP 53 keeps the last measured value
                assert v[f, 52] == v[3 if f < 7 else 6, 52]
                continue
            assert abs(v[f, n - 1] - value) <= fap(n).quant_step, (f, n)
        np.testing.assert_allclose(v[f, 47:50], angles[f], atol=170)
    assert v[5, 5] == v[5, 52]  # stretch_l_cornerlip (6) derived from 53, held with it


def test_c3d_map_errors(tmp_path: Path) -> None:
    with pytest.raises(TrackingError, match=r"both mapped to FP 8\.3"):
        MarkerMap.from_json({"markers": {"A": "8.3", "B": "8.3"}, "head": []})
    with pytest.raises(TrackingError, match=r"markers\['A'\]"):
        MarkerMap.from_json({"markers": {"A": "8.30"}, "head": []})
    with pytest.raises(TrackingError, match="'up'"):
        MarkerMap.from_json({"markers": {"A": "8.3"}, "head": [], "up": "north"})
    bad = tmp_path / "bad.json"
    bad.write_text("{\n 'markers': 1}")
    with pytest.raises(TrackingError, match=r"bad\.json:2"):
        MarkerMap.load(bad)
    with pytest.raises(TrackingError, match="--map"):
        read_track("c3d", tmp_path / "x.c3d")
    with pytest.raises(TrackingError, match="unknown track kind"):
        read_track("kinect", tmp_path / "x")


def test_c3d_reader_names_missing_markers(tmp_path: Path) -> None:
    pts = np.random.default_rng(0).normal(size=(3, 4, 3)) * 50
    path = tmp_path / "few.c3d"
    _write_c3d(path, ["H1", "H2", "H3", "LIP"], pts, 50.0)
    mm = MarkerMap.from_json({"markers": {"NOPE": "8.3"}, "head": ["H1", "H2", "H3"]})
    with pytest.raises(TrackingError, match="none of the 1 mapped markers"):
        read_c3d(path, mm)
    mm = MarkerMap.from_json({"markers": {"LIP": "8.3"}, "head": ["H1", "X2", "X3"]})
    with pytest.raises(TrackingError, match="at least 3 rigid markers"):
        read_c3d(path, mm)
    (tmp_path / "junk.c3d").write_bytes(b"\x00" * 100)
    with pytest.raises(TrackingError, match=r"junk\.c3d"):
        read_c3d(tmp_path / "junk.c3d", mm)


def test_synthetic_c3d_through_the_command_line(
    synthetic_c3d: tuple[Path, Path, list[dict[int, float]], list[tuple[float, float, float]]],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    from protocol.fapfile.reader import read_fap
    from server.cli.main import main

    c3d_path, map_path, faps, _ = synthetic_c3d
    out = tmp_path / "take.fap"
    argv = [
        "track",
        "c3d",
        str(c3d_path),
        "--map",
        str(map_path),
        "--neutral",
        "0",
        "--fit",
        "direct",
    ]
    assert main([*argv, "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "1 frames held the last head pose: 9" in err
    assert "FP 8.3 lost in 3 frames" in err
    fap = read_fap(out.read_text(), str(out), strict=True)
    assert fap.fps == 100.0
    assert len(fap.frames) == 12
    assert fap.frames[2].get(3) == round(faps[2][3])
