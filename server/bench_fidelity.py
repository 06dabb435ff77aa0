"""``facecast bench fidelity``: how closely each deformer reproduces a real tracked face.

The demo face is MediaPipe's canonical face, and MediaPipe's tracker reports its landmarks in
the same vertex index space, so a tracked video gives ground-truth motion for every vertex:

1. each frame's landmarks are similarity-aligned (Umeyama) to the canonical face on points
   that barely move with expression (forehead, nose bridge, temples);
2. the ground-truth displacement of vertex v in frame f is ``aligned_f[v] - aligned_0[v]``,
   relative to the neutral frame (frame 0 unless ``--neutral``), so the person's own
   shape is factored out;
3. every deformer is given only the feature-point vertices' displacements and predicts all
   vertices; errors are scored on the vertices that are not feature points.

Deformers: the paper's three modes, no deformation, a Euclidean raised-cosine deformer (Xface
style, each FP's radius = distance to its nearest other FP) and thin-plate-spline RBF
interpolation. As headroom, the best any FP-driven *linear* deformer can do: a least-squares
map from FP to vertex displacements fitted on one track (``--fit-track``, default: the first
half of the scored track) and scored on the other frames.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.feature_points import FeaturePoint

Array = NDArray[np.float64]
Deformer = Callable[[Array], Array]
"""Maps (K, 3) feature-point displacements to (V, 3) vertex displacements (mesh units)."""

# Canonical-face landmarks that move little with expression: forehead, nose bridge, temples,
# the face oval at the temples and the cheekbone roots. Eye corners are left out because
# blinks and squints move them.
STABLE_LANDMARKS: tuple[int, ...] = (
    10,
    151,
    9,
    8,
    168,
    6,
    197,
    195,
    5,
    127,
    356,
    162,
    389,
    21,
    251,
    54,
    284,
    103,
    332,
    109,
    338,
    67,
    297,
    234,
    454,
    93,
    323,
)

# Inner-lip contour as (upper, lower) vertex pairs facing each other across the mouth slit.
INNER_LIP_PAIRS: tuple[tuple[int, int], ...] = (
    (191, 95),
    (80, 88),
    (81, 178),
    (82, 87),
    (13, 14),
    (312, 317),
    (311, 402),
    (310, 318),
    (415, 324),
)

# Region of a vertex = region of its nearest feature point (Euclidean, neutral pose).
_REGION_OF_GROUP = {3: "eyes", 4: "brows", 5: "cheeks", 8: "lips", 9: "nose", 11: "forehead"}
REGIONS: tuple[str, ...] = ("lips", "eyes", "brows", "cheeks", "jaw", "nose", "forehead")


def region_of(point: FeaturePoint) -> str:
    if point.group == 2:
        return "lips" if 2 <= point.index <= 9 else "jaw"
    return _REGION_OF_GROUP.get(point.group, "other")


@dataclass(frozen=True)
class Track:
    """Tracked landmarks in face axes (+x the face's left, +y up, +z towards the camera).

    ``points``: (T, N, 3) float64 in pixels (x, z scaled by image width, y by height);
    ``valid``: (T,) bool, False where the tracker found no face.
    """

    points: Array
    valid: NDArray[np.bool_]
    fps: float
    source: str


def load_mediapipe_track(path: Path) -> Track:
    """Read the ``.npz`` layout of MediaPipe FaceMesh tracks (see the realdata README)."""
    with np.load(path, allow_pickle=False) as data:
        landmarks = np.asarray(data["landmarks"], dtype=np.float64)
        width = float(data["width"])
        height = float(data["height"])
        fps = float(data["fps"])
    if landmarks.ndim != 3 or landmarks.shape[1] < 468 or landmarks.shape[2] != 3:
        raise ValueError(f"{path}: landmarks must be frames x 468+ x 3, got {landmarks.shape}")
    # Image x runs to the viewer's right, which is the face's own left; image y runs down;
    # MediaPipe z is negative towards the camera.
    points = np.stack(
        [landmarks[..., 0] * width, -landmarks[..., 1] * height, -landmarks[..., 2] * width],
        axis=-1,
    )
    valid = np.all(np.isfinite(points[:, :468]), axis=(1, 2))
    return Track(points[:, :468], valid, fps, str(path))


def similarity_transform(source: Array, target: Array) -> tuple[float, Array, Array]:
    """Umeyama: scale s, rotation R (3, 3), translation t with ``s R source + t ≈ target``."""
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    a, b = source - mu_s, target - mu_t
    cov = b.T @ a / len(source)
    u, sig, vt = np.linalg.svd(cov)
    d = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[2] = -1.0
    rotation = u @ np.diag(d) @ vt
    var = (a**2).sum() / len(source)
    scale = float((sig * d).sum() / var)
    return scale, rotation, mu_t - scale * rotation @ mu_s


def aligned_displacements(track: Track, canonical: Array, neutral: int) -> tuple[Array, list[int]]:
    """Ground truth: (T', V, 3) displacements from the neutral frame, in canonical units."""
    stable = list(STABLE_LANDMARKS)
    aligned = np.empty_like(track.points)
    for f in range(len(track.points)):
        if not track.valid[f]:
            continue
        s, r, t = similarity_transform(track.points[f, stable], canonical[stable])
        aligned[f] = s * track.points[f] @ r.T + t
    if not track.valid[neutral]:
        raise ValueError(f"neutral frame {neutral} of {track.source} has no face")
    frames = [f for f in range(len(track.points)) if track.valid[f] and f != neutral]
    return aligned[frames] - aligned[neutral], frames


def raised_cosine_deformer(neutral: Array, fp_vertices: NDArray[np.int64]) -> Deformer:
    """Xface-style: each FP pushes vertices within its radius by (1 + cos(pi d / r)) / 2."""
    fp_pos = neutral[fp_vertices]
    pair = np.linalg.norm(fp_pos[:, None] - fp_pos[None], axis=-1)
    np.fill_diagonal(pair, np.inf)
    radius = pair.min(axis=1)
    dist = np.linalg.norm(neutral[:, None] - fp_pos[None], axis=-1)
    weights = np.where(dist < radius, 0.5 * (1.0 + np.cos(np.pi * dist / radius)), 0.0)

    def deform(d: Array) -> Array:
        return np.asarray(weights @ d)

    return deform


def thin_plate_deformer(neutral: Array, fp_vertices: NDArray[np.int64]) -> Deformer:
    """Thin-plate-spline RBF interpolation of the FP displacements over all vertices."""
    from scipy.interpolate import RBFInterpolator

    fp_pos = neutral[fp_vertices]

    def deform(d: Array) -> Array:
        return np.asarray(RBFInterpolator(fp_pos, d, kernel="thin_plate_spline")(neutral))

    return deform


def fitted_linear_bound(fit_fp: Array, fit_all: Array) -> Deformer:
    """Least-squares (minimum-norm) linear map from (K, 3) FP to (V, 3) vertex displacements."""
    x = fit_fp.reshape(len(fit_fp), -1)
    y = fit_all.reshape(len(fit_all), -1)
    coef, *_ = np.linalg.lstsq(x, y, rcond=None)
    vertex_count = fit_all.shape[1]

    def deform(d: Array) -> Array:
        return np.asarray((d.reshape(1, -1) @ coef).reshape(vertex_count, 3))

    return deform


def lip_crossings(neutral: Array, predicted: Array) -> bool:
    """True when some upper inner-lip vertex ends up below its lower partner."""
    pos = neutral + predicted
    upper = np.array([u for u, _ in INNER_LIP_PAIRS])
    lower = np.array([lo for _, lo in INNER_LIP_PAIRS])
    return bool(np.any(pos[upper, 1] < pos[lower, 1] - 1e-6))


def score(
    name: str,
    deformer: Deformer,
    truth: Array,
    fp_vertices: NDArray[np.int64],
    neutral: Array,
    regions: dict[str, NDArray[np.int64]],
    ipd: float,
) -> dict[str, Any]:
    """Mean / p95 error over non-FP vertices, per region, and the lip-crossing frame count."""
    mask = np.ones(truth.shape[1], dtype=bool)
    mask[fp_vertices] = False
    errors = np.empty(truth.shape[:2])
    crossings = 0
    for i, frame_truth in enumerate(truth):
        predicted = deformer(frame_truth[fp_vertices])
        errors[i] = np.linalg.norm(predicted - frame_truth, axis=1)
        crossings += lip_crossings(neutral, predicted)
    scored = errors[:, mask]
    result: dict[str, Any] = {
        "deformer": name,
        "mean": float(scored.mean()),
        "p95": float(np.percentile(scored, 95)),
        "mean_ipd": float(scored.mean() / ipd),
        "p95_ipd": float(np.percentile(scored, 95) / ipd),
        "lip_crossing_frames": int(crossings),
        "regions": {},
    }
    for region, idx in regions.items():
        sel = idx[mask[idx]]
        if len(sel):
            result["regions"][region] = float(errors[:, sel].mean())
    return result


def _default_track() -> Path:
    return Path("..") / "shared" / "realdata" / "tracks" / "single_face_mediapipe478.npz"


def _regions(
    neutral: Array, fp_vertices: NDArray[np.int64], points: tuple[FeaturePoint, ...]
) -> dict[str, NDArray[np.int64]]:
    fp_pos = neutral[fp_vertices]
    nearest = np.argmin(np.linalg.norm(neutral[:, None] - fp_pos[None], axis=-1), axis=1)
    names = np.array([region_of(p) for p in points])
    per_vertex = names[nearest]
    return {r: np.flatnonzero(per_vertex == r) for r in REGIONS if np.any(per_vertex == r)}


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Score every deformer on the track; returns the JSON-ready report."""
    from .face import Face

    track_path = Path(args.track) if args.track else _default_track()
    if not track_path.is_file():
        raise FileNotFoundError(f"track file {track_path} not found (pass --track FILE.npz)")
    track = load_mediapipe_track(track_path)
    print(f"fidelity: {track_path.name}: {len(track.points)} frames", file=sys.stderr)
    faces = {mode: Face.demo(mode=mode) for mode in ("faithful", "robust", "continuous")}
    face = faces["robust"]
    neutral = np.asarray(face.neutral, dtype=np.float64)
    fp_vertices = np.asarray(face.weights.fp_vertices, dtype=np.int64)
    truth, _ = aligned_displacements(track, neutral, args.neutral)
    left_pupil = face.fdp.position("3.5", neutral)
    right_pupil = face.fdp.position("3.6", neutral)
    if left_pupil is None or right_pupil is None:
        raise ValueError("the demo FDP lacks the pupils 3.5/3.6 needed for the IPD")
    ipd = float(np.linalg.norm(left_pupil - right_pupil))
    regions = _regions(neutral, fp_vertices, face.feature_points)

    if args.fit_track:
        fit = load_mediapipe_track(Path(args.fit_track))
        fit_truth, _ = aligned_displacements(fit, neutral, args.neutral)
        scored = truth
        fit_note = f"fitted on {Path(args.fit_track).name}, scored on {track_path.name}"
    else:
        half = len(truth) // 2
        fit_truth, scored = truth[:half], truth[half:]
        fit_note = (
            f"fitted on the first {half} frames of {track_path.name}, scored on the other "
            f"{len(truth) - half}; every other deformer is scored on those same frames"
        )
    deformers: dict[str, Deformer] = {
        "none": lambda d: np.zeros_like(neutral),
        "raised_cosine": raised_cosine_deformer(neutral, fp_vertices),
        "thin_plate_spline": thin_plate_deformer(neutral, fp_vertices),
    }
    for mode, f in faces.items():
        deformers[f"paper_{mode}"] = f.weights.apply
    deformers["fitted_linear_bound"] = fitted_linear_bound(fit_truth[:, fp_vertices], fit_truth)
    results = []
    for name, deformer in deformers.items():
        print(f"fidelity: scoring {name}", file=sys.stderr)
        results.append(score(name, deformer, scored, fp_vertices, neutral, regions, ipd))
    by_name = {r["deformer"]: r for r in results}
    robust = by_name["paper_robust"]["mean"]
    report: dict[str, Any] = {
        "track": track_path.name,
        "frames_scored": len(scored),
        "neutral_frame": args.neutral,
        "ipd_mesh_units": ipd,
        "units": "mesh units of the canonical face (cm)",
        "fit": fit_note,
        "results": results,
        "goals": {
            "robust_vs_tps": robust / by_name["thin_plate_spline"]["mean"],
            "robust_vs_raised_cosine": robust / by_name["raised_cosine"]["mean"],
            "robust_lip_crossings": by_name["paper_robust"]["lip_crossing_frames"],
            "targets": "robust/tps <= 0.6, robust/raised_cosine <= 0.8, zero lip crossings",
        },
    }
    if args.plot:
        _plot(results, Path(args.plot))
    return report


def _plot(results: list[dict[str, Any]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r["deformer"] for r in results]
    fig, ax = plt.subplots(figsize=(8, 4))
    x = np.arange(len(names))
    ax.bar(x - 0.2, [r["mean_ipd"] for r in results], 0.4, label="mean")
    ax.bar(x + 0.2, [r["p95_ipd"] for r in results], 0.4, label="95th percentile")
    ax.set_xticks(x, names, rotation=30, ha="right")
    ax.set_ylabel("vertex error / inter-pupil distance")
    ax.set_title("Deformer fidelity on a tracked real face (non-FP vertices)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    print(f"wrote {out}", file=sys.stderr)


def register_bench(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser("fidelity", help="deformer error against a tracked real face")
    p.add_argument("--track", metavar="FILE.npz", help="MediaPipe track (default: realdata)")
    p.add_argument("--fit-track", metavar="FILE.npz", help="track to fit the linear bound on")
    p.add_argument("--neutral", type=int, default=0, help="neutral frame index (default 0)")
    p.add_argument("--json", metavar="OUT", help="also write the JSON report to OUT")
    p.add_argument("--plot", metavar="OUT.png", help="bar chart of the errors")
    p.add_argument("--quick", action="store_true", help="accepted for bench all; no effect")
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    from .cli_bench import write_report

    write_report(run(args), args.json)
    return 0
