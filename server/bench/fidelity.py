"""``facecast bench fidelity``: how closely each deformer reproduces a real tracked face.

The demo face is MediaPipe's canonical face, and MediaPipe's tracker reports its landmarks in
the same vertex index space, so a tracked video gives ground-truth motion for every vertex:

1. each frame's landmarks are similarity-aligned (Umeyama) to the canonical face on points
   that barely move with expression (forehead, nose bridge, temples);
2. the ground-truth displacement of vertex v in frame f is ``aligned_f[v] - aligned_n[v]``,
   relative to the neutral frame n, so the person's own shape is factored out. n is picked
   by the tracker's own rule (:func:`choose_neutral`; ``--neutral N`` overrides): frame 0 of
   the py-feat clip is mistracked (0.11 cm mean offset from the frames after it);
3. every deformer is given only the feature-point vertices' displacements and predicts all
   vertices; errors are scored on the vertices that are not feature points.

Deformers: the paper's three modes, no deformation, a Euclidean raised-cosine deformer (Xface
style, each FP's radius = distance to its nearest other FP) and thin-plate-spline RBF
interpolation. As headroom, the best any FP-driven *linear* deformer can do: a least-squares
map from FP to vertex displacements fitted on one track (``--fit-track``, default: the first
half of the scored track) and scored on the other frames. With one track that bound is
optimistic: both halves show the same expression. A second, tighter-knit bound keeps the
paper's structure and fits only the weights: at each vertex, non-negative weights summing to
one over the FPs that robust mode lets influence it (``fitted_local_convex``).

The report also gives the tracking noise floor (frame-to-frame jitter of the aligned
landmarks), the same scores when the deformers get only what a FAP stream carries
(``fap_driven``: FAP axes of FAP-moved FPs; the rest are static anchors) and, with
``--variants``, the paper modes under other weight parameters (metric, angle limit, support
scale, two-scale interpolation), each also scored on FAP-driven input.
"""

from __future__ import annotations

import argparse
import math
import sys
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.feature_points import FeaturePoint
from server.errors import BenchError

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


_TRACK_LAYOUT = (
    "a MediaPipe FaceMesh track: .npz with landmarks (frames, 468 or 478, 3) normalised image "
    "coordinates, width, height, fps (the layout of realdata/tracks/*_mediapipe478.npz)"
)


def load_mediapipe_track(path: Path) -> Track:
    """Read the ``.npz`` layout of MediaPipe FaceMesh tracks (see the realdata README).

    Raises :class:`~server.errors.BenchError` naming the file and what is wrong with it.
    """
    if path.suffix.lower() == ".csv":
        # OpenFace and similar trackers report 68 landmarks: ground truth at 68 points, not at
        # the demo mesh's 468 vertices, and most feature points would have no input.
        raise BenchError(
            f"{path}: a CSV landmark file (e.g. OpenFace's 68 points) does not cover the demo "
            f"face's vertices; fidelity needs {_TRACK_LAYOUT}"
        )
    with path.open("rb") as head:
        if head.read(4) != b"PK\x03\x04":  # what every .npz starts with (a zip archive)
            raise BenchError(f"{path}: not an .npz archive; fidelity needs {_TRACK_LAYOUT}")
    try:
        with np.load(path, allow_pickle=False) as data:
            landmarks = np.asarray(data["landmarks"], dtype=np.float64)
            width = float(data["width"])
            height = float(data["height"])
            fps = float(data["fps"])
    except (KeyError, ValueError, TypeError, EOFError, zipfile.BadZipFile) as exc:
        detail = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
        raise BenchError(f"{path}: not a track file ({detail}); expected {_TRACK_LAYOUT}") from None
    if landmarks.ndim != 3 or landmarks.shape[1] < 468 or landmarks.shape[2] != 3:
        raise BenchError(
            f"{path}: landmarks must be frames x 468+ x 3, got {landmarks.shape}; "
            f"expected {_TRACK_LAYOUT}"
        )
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
    if not var > 0:
        raise BenchError("the stable landmarks of a frame all coincide: not a tracked face")
    scale = float((sig * d).sum() / var)
    return scale, rotation, mu_t - scale * rotation @ mu_s


def aligned_displacements(track: Track, canonical: Array, neutral: int) -> tuple[Array, list[int]]:
    """Ground truth: (T', V, 3) displacements from the neutral frame, in canonical units."""
    if not 0 <= neutral < len(track.points):
        raise BenchError(
            f"--neutral {neutral} is outside the track's frames 0..{len(track.points) - 1}"
        )
    if not track.valid[neutral]:
        raise BenchError(
            f"--neutral {neutral}: frame {neutral} of {track.source} has no face; pick another"
        )
    aligned = aligned_track(track, canonical)
    frames = [f for f in range(len(track.points)) if track.valid[f] and f != neutral]
    return aligned[frames] - aligned[neutral], frames


# Landmarks of the tracker's neutral-frame rule (client/tracking: mouth 2.2-2.3, eyelids
# 3.1-3.3 and 3.2-3.4 of the MediaPipe map).
_MOUTH_PAIR = (13, 14)
_EYELID_PAIRS = ((386, 374), (159, 145))
NEUTRAL_MOUTH_TOLERANCE = 0.01
NEUTRAL_SMOOTHING = 5


def _running_median(x: Array, width: int) -> Array:
    half = width // 2
    padded = np.pad(x, half, constant_values=np.nan)
    windows = np.lib.stride_tricks.sliding_window_view(padded, width)
    out = np.full(x.shape, np.nan)
    ok = np.isfinite(windows).any(axis=1)
    out[ok] = np.nanmedian(windows[ok], axis=1)
    return out


def choose_neutral(track: Track) -> int:
    """The neutral frame by the live tracker's rule (``client.tracking.pipeline``).

    Mouth gap and eyelid gaps in the image plane (MediaPipe depth is a model guess), divided by
    the RMS radius of the stable landmarks, median-filtered over 5 frames: among the frames
    whose mouth is within 1 % of the most closed, the one with the most open eyes.
    """
    pts = track.points[..., :2]
    stable = pts[:, list(STABLE_LANDMARKS)]
    radius = np.sqrt(((stable - stable.mean(axis=1, keepdims=True)) ** 2).sum(-1).mean(-1))

    def gap(pairs: tuple[tuple[int, int], ...]) -> Array:
        g = np.mean([np.linalg.norm(pts[:, a] - pts[:, b], axis=-1) for a, b in pairs], axis=0)
        raw = np.where(track.valid, g / radius, np.nan)
        smooth = _running_median(raw, NEUTRAL_SMOOTHING)
        smooth[~track.valid] = np.nan
        return smooth

    if not track.valid.any():
        raise BenchError(f"{track.source}: no frame has a face")
    mouth, eyes = gap((_MOUTH_PAIR,)), gap(_EYELID_PAIRS)
    closed = mouth <= np.nanmin(mouth) + NEUTRAL_MOUTH_TOLERANCE
    return int(np.nanargmax(np.where(closed, eyes, -np.inf)))


def aligned_track(track: Track, canonical: Array) -> Array:
    """(T, V, 3) every frame similarity-aligned to the canonical face on the stable points."""
    stable = list(STABLE_LANDMARKS)
    aligned = np.full_like(track.points, np.nan)
    for f in np.flatnonzero(track.valid):
        s, r, t = similarity_transform(track.points[f, stable], canonical[stable])
        aligned[f] = s * track.points[f] @ r.T + t
    return aligned


def tracking_jitter(aligned: Array, width: int = 5) -> dict[str, float]:
    """Noise floor: mean distance (mesh units) of the aligned landmarks from their centred
    ``width``-frame running mean, over all vertices and over the stable ones.

    Real motion within a few frames is included, so this overestimates the noise a little
    while the face moves; a deformer cannot be expected to get below it.
    """
    valid = np.all(np.isfinite(aligned), axis=(1, 2))
    seg = aligned[valid]
    if len(seg) <= width:
        return {"all": float("nan"), "stable": float("nan")}
    kernel = np.ones(width) / width
    smooth = np.apply_along_axis(lambda x: np.convolve(x, kernel, mode="valid"), 0, seg)
    half = width // 2
    dev = np.linalg.norm(seg[half : len(seg) - half] - smooth, axis=-1)
    return {
        "all": float(dev.mean()),
        "stable": float(dev[:, list(STABLE_LANDMARKS)].mean()),
    }


def fitted_local_convex(
    fit_fp: Array, fit_all: Array, support: NDArray[np.bool_], fp_vertices: NDArray[np.int64]
) -> Deformer:
    """Best per-vertex weights of the paper's form, fitted on frames: non-negative, summing to
    one, over the FPs ``support[v]`` (V, K) that may influence vertex v; FPs move exactly.

    The gap between this and a hand-built deformer with the same support is the cost of the
    weight *shape* (eqs. 2-5), not of where the FPs are.
    """
    from scipy.optimize import nnls

    v_count, k = support.shape
    coef = np.zeros((v_count, k))
    penalty = 10.0 * float(np.abs(fit_fp).max() or 1.0)  # enforces sum = 1 softly
    for v in range(v_count):
        cols = np.flatnonzero(support[v])
        if cols.size == 0:
            continue
        a = fit_fp[:, cols, :].transpose(0, 2, 1).reshape(-1, cols.size)
        b = fit_all[:, v, :].reshape(-1)
        a = np.vstack([a, np.full((1, cols.size), penalty)])
        b = np.concatenate([b, [penalty]])
        coef[v, cols] = nnls(a, b)[0]
    coef[fp_vertices] = 0.0
    coef[fp_vertices, np.arange(len(fp_vertices))] = 1.0

    def deform(d: Array) -> Array:
        return np.asarray(coef @ d)

    return deform


def fap_expressible(points: tuple[FeaturePoint, ...]) -> tuple[NDArray[np.bool_], Array]:
    """What a FAP stream can say about each FP: (K, 3) axes some translational low-level FAP
    moves it along, and (K, 3) the only allowed sign there (0 = both; unidirectional FAPs such
    as open_jaw move one way only). FPs no FAP moves (2.11-2.14, most of 9.x, 11.x) are anchors.
    """
    from protocol.faps import FAPS, Motion

    row = {p: k for k, p in enumerate(points)}
    axes = np.zeros((len(points), 3), dtype=np.bool_)
    sign = np.zeros((len(points), 3))
    for f in FAPS:
        if f.motion is not Motion.TRANSLATION or f.axis is None:
            continue
        for point in f.feature_points:
            k = row.get(point)
            if k is not None:
                axes[k, int(f.axis)] = True
                sign[k, int(f.axis)] = float(f.sign) if f.unidirectional else 0.0
    return axes, sign


def fap_filtered(deformer: Deformer, axes: NDArray[np.bool_], sign: Array) -> Deformer:
    """``deformer`` fed only the FP motion a FAP stream carries (see :func:`fap_expressible`)."""

    def deform(d: Array) -> Array:
        kept = np.where(axes, d, 0.0)
        kept = np.where((sign != 0) & (kept * sign < 0), 0.0, kept)
        return deformer(kept)

    return deform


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


def thin_plate_deformer(
    neutral: Array, fp_vertices: NDArray[np.int64], kernel: str = "thin_plate_spline"
) -> Deformer:
    """RBF interpolation of the FP displacements over all vertices (scipy, linear polynomial).

    ``thin_plate_spline`` (r² log r) is the issue's baseline; it minimises bending energy in
    2-D. ``linear`` (r) is the 3-D polyharmonic (biharmonic) spline, the stronger baseline for
    points in space, reported beside it.
    """
    from scipy.interpolate import RBFInterpolator

    fp_pos = neutral[fp_vertices]

    def deform(d: Array) -> Array:
        return np.asarray(RBFInterpolator(fp_pos, d, kernel=kernel)(neutral))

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


# Weight-parameter variants scored by ``--variants`` (name -> WeightParams keyword arguments).
VARIANTS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("faithful", {"mode": "faithful"}),
    ("robust, edge metric (v2 default)", {"mode": "robust", "metric": "edges"}),
    ("robust (unfolded metric, default)", {"mode": "robust"}),
    ("robust, angle limit 70 deg", {"mode": "robust", "angle_limit": math.radians(70)}),
    ("robust, support x1.15", {"mode": "robust", "support_scale": 1.15}),
    ("robust, edges, support x1.15", {"mode": "robust", "metric": "edges", "support_scale": 1.15}),
    ("robust, support x1.3", {"mode": "robust", "support_scale": 1.3}),
    ("continuous, edge metric", {"mode": "continuous", "metric": "edges"}),
    ("continuous (unfolded metric, default)", {"mode": "continuous"}),
    ("continuous, angle limit 70 deg", {"mode": "continuous", "angle_limit": math.radians(70)}),
    ("robust, two-scale", {"mode": "robust", "two_scale": True}),
    ("robust, two-scale, edge metric", {"mode": "robust", "metric": "edges", "two_scale": True}),
    ("continuous, two-scale", {"mode": "continuous", "two_scale": True}),
)


def _neutral(track: Track, requested: int | None) -> tuple[int, str]:
    if requested is not None:
        return requested, "given (--neutral)"
    return choose_neutral(track), "auto: the tracker's rule (mouth most closed, eyes most open)"


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Score every deformer on the track; returns the JSON-ready report."""
    from server.core.face import Face, skin_triangles
    from server.core.weights.compute import compute_weights
    from server.core.weights.params import WeightParams

    track_path = Path(args.track) if args.track else _default_track()
    if not track_path.is_file():
        raise BenchError(f"track file {track_path} not found (pass --track FILE.npz)")
    plot = plot_path(args.plot) if args.plot else None
    track = load_mediapipe_track(track_path)
    print(f"fidelity: {track_path.name}: {len(track.points)} frames", file=sys.stderr)
    fit = None
    if args.fit_track:
        fit = load_mediapipe_track(Path(args.fit_track))
        check_usable_frames(fit, MIN_FIT_FRAMES, "fit")
        check_usable_frames(track, MIN_SCORED_FRAMES, "score")
    else:
        check_usable_frames(track, MIN_FIT_FRAMES + MIN_SCORED_FRAMES, "fit and score")
    faces = {mode: Face.demo(mode=mode) for mode in ("faithful", "robust", "continuous")}
    face = faces["robust"]
    neutral = np.asarray(face.neutral, dtype=np.float64)
    fp_vertices = np.asarray(face.weights.fp_vertices, dtype=np.int64)
    neutral_frame, neutral_rule = _neutral(track, args.neutral)
    truth, _ = aligned_displacements(track, neutral, neutral_frame)
    left_pupil = face.fdp.position("3.5", neutral)
    right_pupil = face.fdp.position("3.6", neutral)
    if left_pupil is None or right_pupil is None:
        raise BenchError("the demo FDP lacks the pupils 3.5/3.6 needed for the IPD")
    ipd = float(np.linalg.norm(left_pupil - right_pupil))
    regions = _regions(neutral, fp_vertices, face.feature_points)

    if fit is not None:
        fit_truth, _ = aligned_displacements(fit, neutral, _neutral(fit, None)[0])
        scored = truth
        fit_note = f"fitted on {Path(args.fit_track).name}, scored on {track_path.name}"
    else:
        half = len(truth) // 2
        fit_truth, scored = truth[:half], truth[half:]
        fit_note = (
            f"fitted on the first {half} frames of {track_path.name}, scored on the other "
            f"{len(truth) - half}; every other deformer is scored on those same frames. "
            "Optimistic: one take, and the scored frames hold the same open-mouth expression "
            "as the last fitted ones, so the fits nearly memorise them (pass --fit-track)"
        )
    support = face.weights.tables[0].coef_matrix(face.weights.fp_count)
    support_mask = np.asarray(support.toarray() > 0)  # type: ignore[attr-defined]
    deformers: dict[str, Deformer] = {
        "none": lambda d: np.zeros_like(neutral),
        "raised_cosine": raised_cosine_deformer(neutral, fp_vertices),
        "thin_plate_spline": thin_plate_deformer(neutral, fp_vertices),
        "biharmonic_spline_3d": thin_plate_deformer(neutral, fp_vertices, kernel="linear"),
    }
    for mode, f in faces.items():
        deformers[f"paper_{mode}"] = f.weights.apply
    deformers["fitted_local_convex"] = fitted_local_convex(
        fit_truth[:, fp_vertices], fit_truth, support_mask, fp_vertices
    )
    deformers["fitted_linear_bound"] = fitted_linear_bound(fit_truth[:, fp_vertices], fit_truth)
    results = []
    for name, deformer in deformers.items():
        print(f"fidelity: scoring {name}", file=sys.stderr)
        results.append(score(name, deformer, scored, fp_vertices, neutral, regions, ipd))
    axes, sign = fap_expressible(face.feature_points)
    fap_driven = []
    baselines = ("none", "raised_cosine", "thin_plate_spline", "biharmonic_spline_3d")
    for name in (*baselines, *(f"paper_{m}" for m in faces)):
        print(f"fidelity: scoring {name} on FAP-expressible input", file=sys.stderr)
        filtered = fap_filtered(deformers[name], axes, sign)
        fap_driven.append(score(name, filtered, scored, fp_vertices, neutral, regions, ipd))
    by_name = {r["deformer"]: r for r in results}
    robust = by_name["paper_robust"]["mean"]
    jitter = tracking_jitter(aligned_track(track, neutral))
    report: dict[str, Any] = {
        "track": track_path.name,
        "frames_scored": len(scored),
        "neutral_frame": neutral_frame,
        "neutral_rule": neutral_rule,
        "ipd_mesh_units": ipd,
        "units": "mesh units of the canonical face (cm)",
        "fit": fit_note,
        "inputs": (
            "every deformer gets the 3-D displacement of all on-mesh FPs of the demo FDP "
            "(FPs that no FAP moves, e.g. 2.11-2.14, 9.x, 11.x, included): an interpolation "
            "test; a FAP stream carries less"
        ),
        "noise_floor": {
            "jitter_all": jitter["all"],
            "jitter_stable": jitter["stable"],
            "note": "mean distance of aligned landmarks from their 5-frame running mean",
        },
        "results": results,
        "fap_driven": {
            "inputs": (
                "only the FP motion a FAP stream carries: the axes translational FAPs move each "
                "FP along (one sign for unidirectional FAPs); every other FP and axis is an "
                f"anchor (D = 0): {int(axes.sum())} of {axes.size} FP components"
            ),
            "results": fap_driven,
        },
        "goals": {
            "robust_vs_tps": robust / by_name["thin_plate_spline"]["mean"],
            "robust_vs_biharmonic_3d": robust / by_name["biharmonic_spline_3d"]["mean"],
            "robust_vs_raised_cosine": robust / by_name["raised_cosine"]["mean"],
            "robust_lip_crossings": by_name["paper_robust"]["lip_crossing_frames"],
            "targets": "robust/tps <= 0.6, robust/raised_cosine <= 0.8, zero lip crossings",
        },
    }
    if args.variants:
        mesh, fdp = face.mesh, face.fdp
        skin = skin_triangles(mesh, fdp)
        masks = np.array([p.mask for p in fdp.points.values()], dtype=np.bool_).reshape(-1, 3)
        variants = []
        for name, kwargs in VARIANTS:
            print(f"fidelity: variant {name}", file=sys.stderr)
            w = compute_weights(mesh.vertices, skin, fp_vertices, masks, WeightParams(**kwargs))
            row = score(name, w.apply, scored, fp_vertices, neutral, regions, ipd)
            fap_input = fap_filtered(w.apply, axes, sign)
            fap_row = score(name, fap_input, scored, fp_vertices, neutral, regions, ipd)
            row["fap_driven_mean"] = fap_row["mean"]
            row["vs_tps"] = row["mean"] / by_name["thin_plate_spline"]["mean"]
            row["params"] = {
                k: (float(v) if isinstance(v, float) else v) for k, v in kwargs.items()
            }
            row["init_ms"] = 1000.0 * w.timings["total"]
            variants.append(row)
        report["variants"] = variants
    if plot is not None:
        _plot(results, plot)
    return report


MIN_FIT_FRAMES = 2
"""Frames the fitted bounds learn from: with one, every FP moves in one fixed proportion."""
MIN_SCORED_FRAMES = 2
"""Frames every deformer is scored on (p95 and per-region figures of one frame are noise)."""


def check_usable_frames(track: Track, need: int, purpose: str) -> None:
    """Raise :class:`BenchError` unless ``track`` has ``need`` frames with a face besides the
    neutral one (the frames the fidelity figures are computed from)."""
    faces = int(np.count_nonzero(track.valid))
    if faces == 0:
        raise BenchError(f"{track.source}: no frame has a face (of {len(track.points)})")
    usable = faces - 1
    if usable < need:
        raise BenchError(
            f"{track.source}: {usable} usable frame(s) (with a face, besides the neutral) of "
            f"{len(track.points)}; need at least {need} to {purpose} on: pass a longer track"
        )


def plot_path(given: str | Path) -> Path:
    """Where ``--plot`` really writes: ``.png`` added when the name has no extension (as
    matplotlib would), refused when matplotlib cannot write its format or it is a directory."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    path = Path(given)
    if path.is_dir():
        raise BenchError(f"--plot {path} is a directory; give a file name such as errors.png")
    if not path.suffix:
        path = path.with_name(path.name + ".png")
    formats = Figure().canvas.get_supported_filetypes()
    if path.suffix[1:].lower() not in formats:
        raise BenchError(
            f"--plot {path}: {path.suffix!r} is not an image format matplotlib writes; "
            f"use one of {', '.join('.' + f for f in sorted(formats))}"
        )
    return path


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
    p.add_argument(
        "--neutral",
        type=int,
        default=None,
        help="neutral frame index (default: the tracker's auto rule)",
    )
    p.add_argument(
        "--variants", action="store_true", help="also score the paper modes' parameter variants"
    )
    p.add_argument("--json", metavar="OUT", help="also write the JSON report to OUT")
    p.add_argument("--plot", metavar="OUT.png", help="bar chart of the errors")
    p.add_argument("--quick", action="store_true", help="accepted for bench all; no effect")
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    from server.cli.bench import write_report
    from server.cli.paths import check_output

    track = args.track or str(_default_track())
    inputs = (("the track", track), ("the fit track", args.fit_track))
    if args.json:
        check_output("--json", args.json, inputs, BenchError)
    if args.plot:
        check_output("--plot", plot_path(args.plot), inputs, BenchError)
    write_report(run(args), args.json)
    return 0
