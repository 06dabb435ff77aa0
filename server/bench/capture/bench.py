"""``facecast bench capture``: how much of a performer's motion the face on screen shows.

For each take (a MediaPipe track of a real video): tracker -> FAPs -> the server's deformation
of the demo face, scored against the video's own landmarks (:mod:`server.bench.capture.scoring`,
docs/TRACKING.md §13). Columns:

* ``default``: what a user gets: the model fit under the shipped calibrated semantics, played by
  ``Face.demo()`` (its provenance names the takes it was fitted on: on those, in-sample);
* ``loto``: with several fit takes, a semantics calibrated on the *other* fit takes
  (leave-one-take-out) with the shipped parameters, tracked and played under it;
* ``standard``: the model fit under the standard semantics, played by the standard face;
* ``today``: the one-axis readout (``--fit direct``) under the standard semantics: the tracker
  as it was;
* bounds: ``full_fp_motion`` (the deformer given the exact 3-D motion of every feature point)
  and ``fap_vertex_map`` (a linear map from the tracker's FAP values to every vertex, fitted
  in-sample: what the FAP values carry at all), for the default's FAPs and today's.

Check takes (``--check-track``, or takes of role ``check``) are scored, never fitted on. The
goal: on check takes the default captures >= 0.60 of the motion, and on every take the
calibrated column (``loto`` where there is one) is never below ``standard`` or ``today``.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from server.bench.capture.scoring import fap_vertex_map, score
from server.bench.fidelity.scoring import vertex_regions
from server.bench.fidelity.track import aligned_track, load_mediapipe_track
from server.errors import BenchError

if TYPE_CHECKING:
    from client.tracking.calibration import CalibrationTake
    from client.tracking.sources import Track
    from protocol.semantics import FapSemantics
    from server.core.face import Face

Array = NDArray[np.float64]

GOAL = 0.60
"""Motion captured on a take no fit has seen (issue: today 0.28)."""


@dataclass
class _Take:
    """One scored take: its client track, aligned truth and what the fit needs."""

    name: str
    role: str  # "fit" or "check"
    path: Path
    track: Track
    truth: Array  # (T, V, 3) aligned landmarks of the frames with a face
    valid: NDArray[np.bool_]
    neutral: int
    calibration: CalibrationTake


def _load(name: str, role: str, path: Path, canonical: Array) -> _Take:
    from client.tracking.calibration import calibration_take
    from client.tracking.model_tracking import landmark_take
    from client.tracking.pipeline import choose_neutral
    from client.tracking.sources import read_mediapipe

    if not path.is_file():
        raise BenchError(f"track {path} not found (pass --track FILE.npz, a MediaPipe track)")
    bench_track = load_mediapipe_track(path)
    track = read_mediapipe(path)
    neutral, _ = choose_neutral(track)
    truth = aligned_track(bench_track, canonical)[bench_track.valid]
    if len(truth) < 2:
        raise BenchError(f"{path}: fewer than 2 frames with a face; nothing to score")
    calibration = calibration_take(name, landmark_take(track, neutral))
    return _Take(name, role, path, track, truth, bench_track.valid, neutral, calibration)


def _faps(take: _Take, fit: str, semantics: str | FapSemantics) -> Array:
    """(T, 68) the tracker's FAPs of the frames with a face, head rotation left out."""
    from client.tracking.pipeline import track_faps

    result = track_faps(take.track, neutral=take.neutral, fit=fit, semantics=semantics)
    values = np.array([f.values for f in result.frames], dtype=np.float64)[take.valid]
    values[:, 47:50] = 0.0
    return values


def _played(face: Face, faps: Array) -> Array:
    """(T, V, 3) the demo face's vertices for each frame's FAPs (mesh units)."""
    out = np.empty((len(faps), face.vertex_count, 3))
    for i, row in enumerate(faps):
        out[i] = face.deform(row.astype(np.float32))
    return out + face.neutral


class _Scorer:
    """The faces, FP vertices and regions every take is scored with."""

    def __init__(self) -> None:
        from server.core.face import Face

        self.standard = Face.demo(semantics="standard")
        self.default = Face.demo()
        self.canonical = np.asarray(self.standard.neutral, dtype=np.float64)
        self.fp_vertices = np.asarray(self.standard.weights.fp_vertices, dtype=np.int64)
        self.regions = vertex_regions(
            self.canonical, self.fp_vertices, self.standard.feature_points
        )

    def __call__(self, predicted: Array, truth: Array) -> dict[str, Any]:
        v = truth.shape[1]
        return score(predicted[:, :v], truth, self.fp_vertices, self.regions)

    def column(self, take: _Take, fit: str, face: Face) -> tuple[dict[str, Any], Array]:
        faps = _faps(take, fit, face.semantics)
        return self(_played(face, faps), take.truth), faps

    def full_fp_motion(self, take: _Take) -> dict[str, Any]:
        d = take.truth - take.truth.mean(axis=0)
        fp = d[:, self.fp_vertices]
        predicted = np.stack([self.standard.weights.apply(f) for f in fp])
        return self(predicted, d)


def _loto(takes: list[_Take], held: _Take) -> FapSemantics | None:
    """A semantics calibrated on the fit takes other than ``held`` (None without any)."""
    from client.tracking.calibration import CalibrationParams, fit_semantics
    from protocol.semantics import shipped_semantics

    others = [t.calibration for t in takes if t.role == "fit" and t is not held]
    if not others:
        return None
    params = shipped_semantics().provenance.get("params", {})
    known = {k: v for k, v in params.items() if k in CalibrationParams.__dataclass_fields__}
    return fit_semantics(others, params=CalibrationParams(**known), name=f"loto-{held.name}")


def _score_take(scorer: _Scorer, takes: list[_Take], take: _Take) -> dict[str, Any]:
    from server.core.face import Face

    print(f"capture: {take.name} ({len(take.truth)} frames)", file=sys.stderr)
    default, faps_default = scorer.column(take, "model", scorer.default)
    today, faps_today = scorer.column(take, "direct", scorer.standard)
    columns: dict[str, Any] = {
        "default": default,
        "standard": scorer.column(take, "model", scorer.standard)[0],
        "today": today,
    }
    loto = _loto(takes, take) if len(takes) > 1 else None
    if loto is not None:
        face = Face.from_parts(scorer.standard.mesh, scorer.standard.fdp, semantics=loto)
        columns["loto"] = scorer.column(take, "model", face)[0]
    columns["full_fp_motion"] = scorer.full_fp_motion(take)
    columns["fap_vertex_map_default"] = scorer(fap_vertex_map(faps_default, take.truth), take.truth)
    columns["fap_vertex_map_today"] = scorer(fap_vertex_map(faps_today, take.truth), take.truth)
    fitted = [t.get("name") for t in scorer.default.semantics.provenance.get("takes", [])]
    calibrated = columns["loto" if "loto" in columns else "default"]["motion_captured"]
    baseline = max(columns["standard"]["motion_captured"], columns["today"]["motion_captured"])
    return {
        "take": take.name,
        "role": take.role,
        "file": take.path.name,
        "frames": len(take.truth),
        "neutral_frame": take.neutral,
        "default_in_sample": take.name in fitted,
        "columns": columns,
        "calibrated_not_worse": bool(calibrated >= baseline),
    }


def _inputs(args: argparse.Namespace) -> list[tuple[str, str, Path]]:
    """(name, role, track path) of every take asked for (tracks, check tracks, pinned takes)."""
    out = [(Path(p).stem, "fit", Path(p)) for p in args.track]
    out += [(Path(p).stem, "check", Path(p)) for p in args.check_track]
    if args.takes:
        from client.cli.takes import TakeProgress
        from client.tracking.takes import TAKES, take, tracked

        names = (
            [t.name for t in TAKES if args.takes == "all" or t.role == args.takes]
            if args.takes in ("all", "fit", "check")
            else [n.strip() for n in args.takes.split(",") if n.strip()]
        )
        progress = TakeProgress()
        paths = tracked(names, progress.download, progress.frames)
        out += [(n, take(n).role, p) for n, p in zip(names, paths, strict=True)]
    if not out:
        raise BenchError(
            "bench capture scores real takes: pass --track FILE.npz (MediaPipe tracks, "
            "facecast track video --npz) or --takes all (the pinned takes, fetched and tracked)"
        )
    return out


def _summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    def mean(column: str, role: str) -> float | None:
        values = [
            r["columns"][column]["motion_captured"]
            for r in rows
            if r["role"] == role and column in r["columns"]
        ]
        return round(float(np.mean(values)), 4) if values else None

    checks = [r["columns"]["default"]["motion_captured"] for r in rows if r["role"] == "check"]
    columns = ("default", "loto", "standard", "today", "full_fp_motion", "fap_vertex_map_today")
    return {
        "mean_fit_takes": {c: mean(c, "fit") for c in columns},
        "mean_check_takes": {c: mean(c, "check") for c in columns},
        "goal": {
            "target": f"default >= {GOAL} on every check take; calibrated never below standard",
            "check_takes_default": checks,
            "met_on_check_takes": bool(checks) and min(checks) >= GOAL,
            "never_worse_than_standard": all(r["calibrated_not_worse"] for r in rows),
        },
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Score every take (module doc); the JSON-ready report."""
    from protocol.semantics import shipped_semantics

    scorer = _Scorer()
    takes = [_load(n, role, p, scorer.canonical) for n, role, p in _inputs(args)]
    rows = [_score_take(scorer, takes, t) for t in takes]
    shipped = shipped_semantics()
    report = {
        "units": "motion captured = 1 - error / error of no motion; errors in cm (canonical face)",
        "scoring": "non-FP vertices, both sides centred on the take's mean, head motion left out",
        "default_semantics": {"name": shipped.name, "provenance": dict(shipped.provenance)},
        "takes": rows,
        **_summary(rows),
    }
    if args.plot:
        _plot(rows, Path(args.plot))
    for r in rows:
        print(_line(r), file=sys.stderr)
    return report


def _line(row: dict[str, Any]) -> str:
    """One take's motion captured per column, for stderr."""
    parts = [f"{row['take']:15} {row['role']:5}"]
    for column in ("default", "loto", "standard", "today", "full_fp_motion"):
        value = row["columns"].get(column, {}).get("motion_captured")
        parts.append(f"{column} {value:.3f}" if value is not None else f"{column}   -  ")
    return "  ".join(parts)


_PLOTTED = ("today", "standard", "loto", "default", "full_fp_motion", "fap_vertex_map_today")


def _plot(rows: list[dict[str, Any]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 4.5))
    x = np.arange(len(rows))
    width = 0.8 / len(_PLOTTED)
    for i, column in enumerate(_PLOTTED):
        values = [r["columns"].get(column, {}).get("motion_captured", np.nan) for r in rows]
        ax.bar(x + (i - len(_PLOTTED) / 2 + 0.5) * width, values, width, label=column)
    ax.axhline(GOAL, color="black", linestyle="--", linewidth=1, label=f"goal {GOAL}")
    ax.set_xticks(x, [f"{r['take']}\n({r['role']})" for r in rows])
    ax.set_ylabel("motion captured (1 - error / no-motion error)")
    ax.set_title("Capture fidelity: tracker -> FAPs -> the demo face, against the video")
    ax.set_ylim(min(0.0, ax.get_ylim()[0]), 1.0)
    ax.legend(fontsize=8, ncol=4, loc="upper left")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    print(f"wrote {out}", file=sys.stderr)


def register_bench(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser("capture", help="motion captured: real takes -> FAPs -> the face")
    p.add_argument(
        "--track", action="append", default=[], metavar="T.npz", help="a fit take (MediaPipe)"
    )
    p.add_argument(
        "--check-track",
        action="append",
        default=[],
        metavar="T.npz",
        help="a take scored but never fitted on",
    )
    p.add_argument(
        "--takes", metavar="NAMES", help="pinned takes: all, fit, check, or names (comma-separated)"
    )
    p.add_argument("--json", metavar="OUT", help="also write the JSON report to OUT")
    p.add_argument("--plot", metavar="OUT.png", help="bar chart per take")
    p.add_argument("--quick", action="store_true", help="accepted for bench all; no effect")
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    from server.bench.fidelity.bench import plot_path
    from server.cli.bench import write_report
    from server.cli.paths import check_output

    inputs = tuple(("a track", t) for t in (*args.track, *args.check_track))
    if args.json:
        check_output("--json", args.json, inputs, BenchError)
    if args.plot:
        args.plot = str(plot_path(args.plot))
        check_output("--plot", args.plot, inputs, BenchError)
    write_report(run(args), args.json)
    return 0
