"""``facecast bench fidelity``: its building blocks, and a run on the real tracked face."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from server.bench import fidelity as bf
from server.errors import BenchError, MeshError


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.asarray(np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx)


def test_umeyama_recovers_a_known_similarity() -> None:
    rng = np.random.default_rng(0)
    source = rng.normal(size=(30, 3))
    rot = _rotation(np.array([0.3, -1.0, 0.5]), 0.7)
    target = 2.5 * source @ rot.T + np.array([1.0, -2.0, 3.0])
    s, r, t = bf.similarity_transform(source, target)
    assert s == pytest.approx(2.5)
    np.testing.assert_allclose(r, rot, atol=1e-12)
    np.testing.assert_allclose(t, [1.0, -2.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(s * source @ r.T + t, target, atol=1e-12)


def test_umeyama_never_returns_a_reflection() -> None:
    rng = np.random.default_rng(1)
    source = rng.normal(size=(20, 3))
    mirrored = source * [-1.0, 1.0, 1.0]
    _, r, _ = bf.similarity_transform(source, mirrored)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_lip_crossing_detector() -> None:
    neutral = np.zeros((468, 3))
    for upper, lower in bf.INNER_LIP_PAIRS:
        neutral[upper, 1], neutral[lower, 1] = 0.1, -0.1
    still = np.zeros_like(neutral)
    assert not bf.lip_crossings(neutral, still)
    opened = still.copy()
    opened[[lo for _, lo in bf.INNER_LIP_PAIRS], 1] = -1.0
    assert not bf.lip_crossings(neutral, opened)
    crossed = still.copy()
    upper, lower = bf.INNER_LIP_PAIRS[4]
    crossed[upper, 1] = -0.3  # one upper vertex drops below its lower partner
    assert bf.lip_crossings(neutral, crossed)


def test_fitted_linear_bound_reproduces_a_linear_map() -> None:
    rng = np.random.default_rng(2)
    k, v = 4, 9
    true_map = rng.normal(size=(k * 3, v * 3))
    fp = rng.normal(size=(40, k, 3))
    allv = (fp.reshape(40, -1) @ true_map).reshape(40, v, 3)
    deform = bf.fitted_linear_bound(fp, allv)
    probe = rng.normal(size=(k, 3))
    np.testing.assert_allclose(deform(probe), (probe.reshape(1, -1) @ true_map).reshape(v, 3))


def test_fitted_local_convex_recovers_convex_weights() -> None:
    rng = np.random.default_rng(3)
    fp_vertices = np.array([0, 1, 2])
    weights = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.2, 0.8, 0.0], [0.5, 0.25, 0.25]])
    support = weights > 0
    support[3, 2] = True  # allowed but unused: the fit must find ~0 there
    fp = rng.normal(size=(30, 3, 3))
    allv = np.einsum("vk,tka->tva", weights, fp)
    deform = bf.fitted_local_convex(fp, allv, support, fp_vertices)
    probe = rng.normal(size=(3, 3))
    np.testing.assert_allclose(deform(probe), weights @ probe, atol=1e-3)


def test_tracking_jitter_measures_noise_not_motion() -> None:
    rng = np.random.default_rng(5)
    frames = np.linspace(0, 1, 60)[:, None, None] * np.ones((60, 468, 3))  # slow drift
    noisy = frames + rng.normal(scale=0.01, size=frames.shape)
    jitter = bf.tracking_jitter(noisy)
    # E|n - mean of 5| for 3-D Gaussian noise sigma: ~1.6 sigma * sqrt(4/5)
    assert 0.01 < jitter["all"] < 0.02
    assert bf.tracking_jitter(frames)["all"] < 1e-9


def _args(track: Path, **extra: object) -> argparse.Namespace:
    base: dict[str, object] = {
        "track": str(track),
        "fit_track": None,
        "neutral": None,
        "plot": None,
        "variants": False,
    }
    base.update(extra)
    return argparse.Namespace(**base)


@pytest.fixture(scope="module")
def report(realdata: Path) -> dict[str, Any]:
    track = realdata / "tracks" / "single_face_mediapipe478.npz"
    if not track.is_file():
        pytest.skip(f"{track} is absent")
    try:
        return bf.run(_args(track))
    except MeshError as exc:  # the demo face needs the npm package
        pytest.skip(str(exc))


def test_real_track_neutral_is_the_trackers_choice(realdata: Path) -> None:
    track = bf.load_mediapipe_track(realdata / "tracks" / "single_face_mediapipe478.npz")
    # Frame 0 of the py-feat clip is mistracked; the live tracker's rule picks frame 8.
    assert bf.choose_neutral(track) == 8


def test_real_track_robust_beats_the_baselines(report: dict[str, Any]) -> None:
    results = {r["deformer"]: r for r in report["results"]}
    robust = results["paper_robust"]
    assert report["neutral_frame"] == 8
    assert robust["lip_crossing_frames"] == 0
    assert robust["mean"] < 0.8 * results["raised_cosine"]["mean"]
    assert robust["mean"] < results["thin_plate_spline"]["mean"]
    assert robust["mean"] < 0.5 * results["none"]["mean"]
    # The headroom rows are below every hand-built deformer, and above the noise floor.
    floor = report["noise_floor"]["jitter_stable"]
    for bound in ("fitted_local_convex", "fitted_linear_bound"):
        assert floor < results[bound]["mean"] < robust["mean"]
    assert set(robust["regions"]) >= {"lips", "eyes", "brows", "cheeks", "jaw"}
    for r in results.values():
        assert r["mean_ipd"] == pytest.approx(r["mean"] / report["ipd_mesh_units"])


def test_fap_expressible_inputs() -> None:
    from protocol.feature_points import fp

    points = (fp("2.1"), fp("2.11"), fp("8.3"), fp("11.1"))
    axes, sign = bf.fap_expressible(points)
    # 2.1: shift_jaw x, open_jaw y (down only), thrust_jaw z (forward only).
    assert axes[0].tolist() == [True, True, True]
    assert sign[0].tolist() == [0.0, -1.0, 1.0]
    assert not axes[1].any()  # chin corner: no FAP moves it, an anchor
    assert axes[2].tolist() == [True, True, False]  # outer lip corner: stretch and raise
    assert not axes[3].any()
    seen: list[np.ndarray] = []

    def spy(d: np.ndarray) -> np.ndarray:
        seen.append(d)
        return d

    d = np.array([[0.1, 0.5, -0.2], [1.0, 1.0, 1.0], [0.3, -0.4, 0.9], [1.0, 1.0, 1.0]])
    bf.fap_filtered(spy, axes, sign)(d)
    # open_jaw cannot raise the jaw, thrust_jaw cannot pull it back: those parts are lost.
    expected = np.zeros((4, 3))
    expected[0, 0] = 0.1
    expected[2, :2] = [0.3, -0.4]
    np.testing.assert_allclose(seen[0], expected)


def test_real_track_fap_driven_scores(report: dict[str, Any]) -> None:
    fap = {r["deformer"]: r for r in report["fap_driven"]["results"]}
    full = {r["deformer"]: r for r in report["results"]}
    # A FAP stream carries less than the tracked FPs: every deformer does worse with it.
    for name in ("paper_robust", "thin_plate_spline"):
        assert fap[name]["mean"] > full[name]["mean"]
    assert fap["paper_robust"]["mean"] < fap["none"]["mean"]
    assert fap["none"]["mean"] == pytest.approx(full["none"]["mean"])


def test_real_track_two_scale_variant(realdata: Path) -> None:
    track = realdata / "tracks" / "single_face_mediapipe478.npz"
    if not track.is_file():
        pytest.skip(f"{track} is absent")
    try:
        report = bf.run(_args(track, variants=True))
    except MeshError as exc:
        pytest.skip(str(exc))
    rows = {r["deformer"]: r for r in report["variants"]}
    plain, two = rows["robust (unfolded metric, default)"], rows["robust, two-scale"]
    assert two["params"] == {"mode": "robust", "two_scale": True}
    # Measured: mean -8 %, p95 -32 %; asserted with margin (an interpolation, no fit).
    assert two["mean"] < 0.97 * plain["mean"]
    assert two["p95"] < 0.8 * plain["p95"]
    assert two["regions"]["lips"] < plain["regions"]["lips"]
    assert two["lip_crossing_frames"] == 0
    assert two["fap_driven_mean"] < plain["fap_driven_mean"]
    assert two["vs_tps"] == pytest.approx(
        two["mean"] / {r["deformer"]: r for r in report["results"]}["thin_plate_spline"]["mean"]
    )


def _npz(path: Path, **arrays: Any) -> Path:
    np.savez(path, **arrays)
    return path


def test_unusable_track_files_get_one_clear_error(tmp_path: Path) -> None:
    from server.cli.main import main

    csv = tmp_path / "openface.csv"
    csv.write_text("frame, confidence, success, x_0\n1, 0.98, 1, 301.2\n", "utf-8")
    other = tmp_path / "motion.c3d"
    other.write_bytes(b"\x02\x50" + bytes(510))
    thin = _npz(
        tmp_path / "thin.npz", landmarks=np.zeros((4, 68, 3)), width=640, height=480, fps=30
    )
    unnamed = _npz(tmp_path / "unnamed.npz", points=np.zeros((4, 468, 3)))
    cases = [
        (csv, "does not cover the demo face's vertices"),
        (other, "not an .npz archive"),
        (thin, r"landmarks must be frames x 468\+ x 3, got \(4, 68, 3\)"),
        (unnamed, "landmarks is not a file in the archive"),
    ]
    for path, reason in cases:
        with pytest.raises(BenchError, match=reason) as caught:
            bf.load_mediapipe_track(path)
        assert str(path) in str(caught.value)
        assert "MediaPipe FaceMesh track" in str(caught.value)  # says what would work
    # on the command line: one line on stderr and exit code 1, not a traceback
    assert main(["bench", "fidelity", "--track", str(csv)]) == 1


def test_a_neutral_frame_outside_the_track_is_refused() -> None:
    track = bf.Track(np.zeros((3, 468, 3)), np.array([True, False, True]), 30.0, "t.npz")
    canonical = np.random.default_rng(2).normal(size=(468, 3))
    with pytest.raises(BenchError, match=r"--neutral 7 is outside the track's frames 0\.\.2"):
        bf.aligned_displacements(track, canonical, 7)
    with pytest.raises(BenchError, match=r"frame 1 of t\.npz has no face"):
        bf.aligned_displacements(track, canonical, 1)
