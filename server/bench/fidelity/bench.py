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
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from server.bench.fidelity.deformers import (
    Deformer,
    fap_expressible,
    fap_filtered,
    fitted_linear_bound,
    fitted_local_convex,
    raised_cosine_deformer,
    thin_plate_deformer,
)
from server.bench.fidelity.scoring import score, vertex_regions
from server.bench.fidelity.track import (
    MIN_FIT_FRAMES,
    MIN_SCORED_FRAMES,
    Array,
    Track,
    aligned_displacements,
    aligned_track,
    check_usable_frames,
    choose_neutral,
    load_mediapipe_track,
    tracking_jitter,
)
from server.errors import BenchError

if TYPE_CHECKING:
    from server.core.face import Face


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
    from server.core.face import Face

    if not args.track:
        raise BenchError(
            "bench fidelity scores the deformers against a real face: pass --track FILE.npz, a "
            "MediaPipe FaceMesh track (landmarks, fps, width, height)"
        )
    track_path = Path(args.track)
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
    regions = vertex_regions(neutral, fp_vertices, face.feature_points)
    fit_truth, scored, fit_note = _fit_and_scored(truth, fit, neutral, args.fit_track, track_path)
    scorer = _Scorer(scored, fp_vertices, neutral, regions, ipd)
    deformers = _deformers(faces, neutral, fp_vertices, fit_truth)
    results = []
    for name, deformer in deformers.items():
        print(f"fidelity: scoring {name}", file=sys.stderr)
        results.append(scorer(name, deformer))
    axes, sign = fap_expressible(face.feature_points)
    fap_driven = []
    for name in (*_BASELINES, *(f"paper_{m}" for m in faces)):
        print(f"fidelity: scoring {name} on FAP-expressible input", file=sys.stderr)
        fap_driven.append(scorer(name, fap_filtered(deformers[name], axes, sign)))
    jitter = tracking_jitter(aligned_track(track, neutral))
    report: dict[str, Any] = {
        "track": track_path.name,
        "frames_scored": len(scored),
        "neutral_frame": neutral_frame,
        "neutral_rule": neutral_rule,
        "ipd_mesh_units": ipd,
        "units": "mesh units of the canonical face (cm)",
        "fit": fit_note,
        **_figures(results, fap_driven, jitter, axes),
    }
    if args.variants:
        tps = next(r for r in results if r["deformer"] == "thin_plate_spline")["mean"]
        report["variants"] = _variants(face, scorer, axes, sign, tps)
    if plot is not None:
        _plot(results, plot)
    return report


_BASELINES = ("none", "raised_cosine", "thin_plate_spline", "biharmonic_spline_3d")
"""The deformers that are not the paper's, also scored on FAP-driven input."""


@dataclass(frozen=True)
class _Scorer:
    """What every deformer is scored against: (T, V, 3) ``truth`` displacements of the scored
    frames, the (K,) FP vertices, the (V, 3) neutral face, the face regions and the IPD."""

    truth: Array
    fp_vertices: NDArray[np.int64]
    neutral: Array
    regions: dict[str, NDArray[np.int64]]
    ipd: float

    def __call__(self, name: str, deformer: Deformer) -> dict[str, Any]:
        return score(
            name, deformer, self.truth, self.fp_vertices, self.neutral, self.regions, self.ipd
        )


def _fit_and_scored(
    truth: Array, fit: Track | None, neutral: Array, fit_name: str | None, track_path: Path
) -> tuple[Array, Array, str]:
    """The frames the fitted bounds learn from, the frames every deformer is scored on, and
    a note saying which: another track (``fit``), else the two halves of ``truth``."""
    if fit is not None:
        fit_truth, _ = aligned_displacements(fit, neutral, _neutral(fit, None)[0])
        return (
            fit_truth,
            truth,
            f"fitted on {Path(str(fit_name)).name}, scored on {track_path.name}",
        )
    half = len(truth) // 2
    note = (
        f"fitted on the first {half} frames of {track_path.name}, scored on the other "
        f"{len(truth) - half}; every other deformer is scored on those same frames. "
        "Optimistic: one take, and the scored frames hold the same open-mouth expression "
        "as the last fitted ones, so the fits nearly memorise them (pass --fit-track)"
    )
    return truth[:half], truth[half:], note


def _deformers(
    faces: dict[str, Face], neutral: Array, fp_vertices: NDArray[np.int64], fit_truth: Array
) -> dict[str, Deformer]:
    """Every deformer scored, by name: the baselines, the paper's modes, the fitted bounds."""
    robust = faces["robust"].weights
    support = robust.tables[0].coef_matrix(robust.fp_count)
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
    return deformers


def _figures(
    results: list[dict[str, Any]],
    fap_driven: list[dict[str, Any]],
    jitter: dict[str, float],
    axes: NDArray[np.bool_],
) -> dict[str, Any]:
    """The report's inputs, noise floor, scores and goals."""
    by_name = {r["deformer"]: r for r in results}
    robust = by_name["paper_robust"]["mean"]
    return {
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


def _variants(
    face: Face, scorer: _Scorer, axes: NDArray[np.bool_], sign: Array, tps_mean: float
) -> list[dict[str, Any]]:
    """The paper modes under other weight parameters (:data:`VARIANTS`), each also scored on
    FAP-driven input."""
    from server.core.face import skin_triangles
    from server.core.weights.compute import compute_weights
    from server.core.weights.params import WeightParams

    mesh, fdp = face.mesh, face.fdp
    skin = skin_triangles(mesh, fdp)
    masks = np.array([p.mask for p in fdp.points.values()], dtype=np.bool_).reshape(-1, 3)
    fp_vertices = scorer.fp_vertices
    variants = []
    for name, kwargs in VARIANTS:
        print(f"fidelity: variant {name}", file=sys.stderr)
        w = compute_weights(mesh.vertices, skin, fp_vertices, masks, WeightParams(**kwargs))
        row = scorer(name, w.apply)
        row["fap_driven_mean"] = scorer(name, fap_filtered(w.apply, axes, sign))["mean"]
        row["vs_tps"] = row["mean"] / tps_mean
        row["params"] = {k: (float(v) if isinstance(v, float) else v) for k, v in kwargs.items()}
        row["init_ms"] = 1000.0 * w.timings["total"]
        variants.append(row)
    return variants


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
    p.add_argument("--track", metavar="FILE.npz", help="MediaPipe FaceMesh track (required)")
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

    inputs = (("the track", args.track), ("the fit track", args.fit_track))
    if args.json:
        check_output("--json", args.json, inputs, BenchError)
    if args.plot:
        check_output("--plot", plot_path(args.plot), inputs, BenchError)
    write_report(run(args), args.json)
    return 0
