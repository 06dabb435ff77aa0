"""The model fit: FAPs whose deformation under the semantics matches what was tracked.

Round trips with ground truth: known FAPs -> the server's deformation of the demo face (a
MediaPipe track, ``tests.support.demo_takes``) or the semantics' rows at a synthetic performer's
markers -> the tracker -> the same FAPs and the same motion.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from client.errors import TrackingError
from client.tracking.faps_from_points import FapuMeasurement
from client.tracking.headmotion import RigidPose
from client.tracking.landmark_model import landmark_model
from client.tracking.landmarks import LandmarkTake
from client.tracking.model_tracking import landmark_fit, resolve_fit
from client.tracking.pipeline import track_faps
from client.tracking.sources import Track, read_mediapipe
from protocol.faps import NUM_FAPS, Fapu
from protocol.semantics import fap_rows, resolve_semantics
from server.core.face import Face
from tests.support.demo_takes import SCALE, demo_landmarks, expression_frames, write_demo_track
from tests.support.tracking import load_face, synth_fapu0

WELL_SEEN = (3, 19, 20, 53, 54)
"""FAPs whose motion no other FAP of the frames imitates closely."""

BROWS = (31, 32)
"""Left out of the exact round trips: the demo face's weights spread a brow raise over the
forehead's stable landmarks, which the head fit takes as rigid (docs/TRACKING.md §10.1), so a
raised brow reads partly as a small head nod."""


def _values(frames: list[dict[int, float]]) -> np.ndarray:
    out = np.zeros((len(frames), NUM_FAPS))
    for i, f in enumerate(frames):
        for n, v in f.items():
            out[i, n - 1] = v
    return out


@pytest.mark.parametrize("semantics", ["standard", "calibrated"])
def test_the_fit_inverts_the_servers_deformation(semantics: str) -> None:
    """Given the demo face's own landmark motion (no head fit in between), the fit finds the
    FAPs that made it, to the ridge's shrinkage."""
    face = Face.demo(semantics=semantics)
    frames = expression_frames(10)
    verts = demo_landmarks(face, frames)[:, :468] * np.array([1.0, -1.0, -1.0]) * SCALE
    n = len(frames)
    take = LandmarkTake(
        neutral=0,
        points=verts,
        displacements=verts - verts[0],
        fp_points=np.zeros((n, 0, 3)),
        poses=[RigidPose.identity()] * n,
        r0=np.eye(3),
        fapu=FapuMeasurement({u: v * 1024 for u, v in face.fapu.items() if u is not Fapu.AU}),
        fit_rms=np.zeros(n),
        notes=(),
    )
    fit = landmark_fit(take, face.semantics)
    known = _values(frames)
    for m in fit.faps:
        if np.any(known[:, m - 1]):
            np.testing.assert_allclose(fit.values[:, m - 1], known[:, m - 1], atol=3.0, err_msg=m)
    assert float(np.max(fit.rms)) < 1e-3 * float(np.abs(take.displacements).max())


@pytest.mark.parametrize("semantics", ["standard", "calibrated"])
def test_the_demo_face_tracks_back_to_its_motion(tmp_path: Path, semantics: str) -> None:
    """Through the whole tracker (file, head fit on the stable landmarks, FAPU) the motion
    comes back, up to what the demo face's weights drag along on the stable landmarks, which
    the head fit takes as rigid (docs/TRACKING.md §10.1): the demo face's jaw moves the face
    oval at the cheekbones by 13 % of the chin's motion, which a real face does not."""
    face = Face.demo(semantics=semantics)
    frames = [{n: v for n, v in f.items() if n not in BROWS} for f in expression_frames(12)]
    path = write_demo_track(tmp_path / "demo.npz", face, frames)
    result = track_faps(read_mediapipe(path), neutral=0, semantics=semantics)
    assert result.summary.fit == "model"
    assert result.summary.semantics == face.semantics.name
    got = np.array([f.values for f in result.frames], dtype=np.float64)
    truth = demo_landmarks(face, frames)[:, :468]
    played = [{n + 1: float(v) for n, v in enumerate(row) if n >= 2} for row in got]
    replayed = demo_landmarks(face, played)[:, :468]
    motion = np.linalg.norm(truth - truth[0], axis=-1)
    error = np.linalg.norm(replayed - truth, axis=-1)
    assert error.mean() < 0.5 * motion.mean()  # a wrong axis, sign or unit gives > 100 %
    known = _values(frames)
    for n in WELL_SEEN:
        assert np.corrcoef(got[:, n - 1], known[:, n - 1])[0, 1] > 0.9, n


def test_head_turns_are_taken_out_on_the_stable_landmarks(tmp_path: Path) -> None:
    face = Face.demo()
    frames = [{}, {3: 300.0, 48: 8000.0, 49: -12000.0, 50: 5000.0}, {19: 600.0, 49: 20000.0}]
    path = write_demo_track(tmp_path / "turn.npz", face, frames)
    result = track_faps(read_mediapipe(path), neutral=0)
    got = np.array([f.values for f in result.frames], dtype=np.float64)
    for i, frame in enumerate(frames):
        for n in (48, 49, 50):
            assert got[i, n - 1] == pytest.approx(frame.get(n, 0.0), abs=300.0), (i, n)
    assert got[1, 2] == pytest.approx(300.0, rel=0.15)  # the jaw, seen through the head turn
    assert got[2, 18] == pytest.approx(600.0, rel=0.15)  # the eyelid


def test_frames_without_a_face_hold_the_last_faps(tmp_path: Path) -> None:
    face = Face.demo()
    frames = [{}, {3: 200.0}, {3: 400.0}, {3: 400.0}]
    landmarks = demo_landmarks(face, frames)
    landmarks[2] = np.nan
    path = tmp_path / "gap.npz"
    np.savez(path, landmarks=landmarks, fps=30.0, width=SCALE, height=SCALE)
    result = track_faps(read_mediapipe(path), neutral=0)
    assert result.summary.no_face == [2]
    np.testing.assert_array_equal(result.frames[2].values, result.frames[1].values)
    assert result.frames[3].values[2] > result.frames[1].values[2]


def _marker_track(frames: list[dict[int, float]], semantics: str) -> Track:
    """A synthetic performer's markers moved by the semantics' rows (no head motion)."""
    synth = load_face()
    fapu = {u: v / 1024.0 for u, v in synth_fapu0(synth).items()}
    rows = fap_rows(
        resolve_semantics(semantics), synth.labels, fapu, links=landmark_model().links
    ).reshape(len(synth.labels), 3, NUM_FAPS)
    values = _values(frames)
    points = synth.points[None] + np.einsum("kan,fn->fka", rows, values)
    head = np.repeat(synth.head[None], len(frames), axis=0)
    return Track(
        kind="synthetic",
        source="synthetic",
        labels=synth.labels,
        points=points,
        head=head,
        head_names=synth.head_names,
        times=np.arange(len(frames)) / 60.0,
        fps=60.0,
        units="mm",
        up=np.array([0.0, 1.0, 0.0]),
    )


def test_markers_are_fitted_with_the_rows_at_their_own_points() -> None:
    frames = [{}, {3: 300.0, 53: 100.0}, {19: 500.0, 31: 200.0}, {5: -150.0, 12: 80.0}]
    result = track_faps(_marker_track(frames, "calibrated"), neutral=0)
    assert result.summary.fit == "model"
    assert "feature points" in result.summary.model_points
    got = np.array([f.values for f in result.frames], dtype=np.float64)
    known = _values(frames)
    for n in (3, 19, 31, 53):
        np.testing.assert_allclose(got[:, n - 1], known[:, n - 1], atol=15.0)


def test_direct_reads_only_the_standard_semantics() -> None:
    assert resolve_fit("direct", None)[1].is_standard
    assert resolve_fit(None, None) == ("model", resolve_semantics("calibrated"))
    with pytest.raises(TrackingError, match="--fit direct"):
        resolve_fit("direct", "calibrated")
    with pytest.raises(TrackingError, match="unknown fit"):
        resolve_fit("magic", None)
