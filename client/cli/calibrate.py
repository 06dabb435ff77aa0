"""``facecast calibrate``: fit a FAP semantics on real takes (:mod:`client.tracking.calibration`).

Examples::

    facecast calibrate --track a.npz --track b.npz --out semantics.json
    facecast calibrate --takes fit --out semantics.json        # the pinned fit takes
    facecast serve --semantics semantics.json                  # play it

Each track is a MediaPipe Face Mesh ``.npz`` (``facecast track video --npz``); ``--takes`` names
pinned takes (``facecast takes list``; ``fit`` = every take of role fit), fetched and tracked
when not cached. The semantics is written as ``facecast-semantics/1`` JSON with its provenance.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path
from typing import Any

from client.errors import TrackingError


def register(subparsers: Any) -> None:
    """Add the ``calibrate`` command."""
    p = subparsers.add_parser(
        "calibrate",
        help="fit a FAP semantics (FAPs -> 3-D feature-point motion) on tracked takes",
        description="Fit a calibrated FAP semantics on MediaPipe tracks, shrunk toward the "
        "standard semantics (docs/TRACKING.md §11).",
    )
    p.add_argument("--track", action="append", default=[], metavar="T.npz", help="a track")
    p.add_argument(
        "--takes", metavar="NAMES", help="pinned takes, comma-separated, or 'fit' for all fit takes"
    )
    p.add_argument("--out", required=True, metavar="semantics.json", help="where to write it")
    p.add_argument("--name", default="calibrated", help="the semantics' name (mesh_info says it)")
    p.add_argument("--shrinkage", type=float, help="λ toward the standard (default 0.3)")
    p.add_argument("--iterations", type=int, help="alternations (default 16)")
    p.set_defaults(func=calibrate_command, command="calibrate")


def _inputs(args: argparse.Namespace) -> list[tuple[str, Path, str]]:
    """(name, track path, where it came from) of every take asked for."""
    from client.tracking.takes import TAKES, take, tracked

    out = [(Path(t).stem, Path(t), f"file {Path(t).name}") for t in args.track]
    if args.takes:
        from client.cli.takes import TakeProgress

        names = (
            [t.name for t in TAKES if t.role == "fit"]
            if args.takes == "fit"
            else [n.strip() for n in args.takes.split(",") if n.strip()]
        )
        progress = TakeProgress()
        paths = tracked(names, progress.download, progress.frames)
        out += [(n, p, take(n).pin) for n, p in zip(names, paths, strict=True)]
    if not out:
        raise TrackingError("give --track T.npz (one or more) or --takes NAMES")
    return out


def calibrate_command(args: argparse.Namespace) -> int:
    from client.cli.outputs import refuse_overwriting_inputs
    from client.tracking.calibration import CalibrationParams, calibration_take, fit_semantics
    from client.tracking.model_tracking import landmark_take
    from client.tracking.pipeline import choose_neutral
    from client.tracking.sources import read_mediapipe
    from protocol.semantics import semantics_to_json

    inputs = _inputs(args)
    refuse_overwriting_inputs(args.out, {f"track {n}": p for n, p, _ in inputs}, "--out")
    defaults = CalibrationParams()
    params = CalibrationParams(
        shrinkage=defaults.shrinkage if args.shrinkage is None else args.shrinkage,
        iterations=defaults.iterations if args.iterations is None else args.iterations,
    )
    takes, record = [], []
    for name, path, origin in inputs:
        track = read_mediapipe(path)
        neutral, _ = choose_neutral(track)
        takes.append(calibration_take(name, landmark_take(track, neutral), params))
        assert track.landmarks is not None
        digest = hashlib.sha256(track.landmarks.tobytes()).hexdigest()
        record.append(
            {"name": name, "source": origin, "neutral": neutral, "landmarks_sha256": digest}
        )
        print(f"calibrate: {name}: {len(track)} frames, neutral {neutral}", file=sys.stderr)
    from client.tracking.facemesh import TRACKER_NAME, VIDEO_SETTINGS
    from client.tracking.landmark_model import landmark_model

    semantics = fit_semantics(
        takes,
        params=params,
        name=args.name,
        provenance={
            "inputs": record,
            "tracker": f"{TRACKER_NAME}({VIDEO_SETTINGS})",
            "model": landmark_model().source,
        },
        progress=lambda line: print(line, file=sys.stderr),
    )
    text = json.dumps(semantics_to_json(semantics), indent=1) + "\n"
    Path(args.out).write_text(text, encoding="utf-8")
    print(f"wrote the semantics {semantics.name!r} to {args.out}", file=sys.stderr)
    return 0
