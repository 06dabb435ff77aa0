"""Golden vectors shared by the Python tracker and the in-page capture (capture/fapmath.js).

``tests/vectors/tracking/mediapipe_single_face.json`` holds a slice of a real MediaPipe track
(only the landmarks the FP map and the head fit read) and the FAPs the Python pipeline's
one-axis readout (``fit="direct"``) makes of it; ``mediapipe_single_face_model.json`` holds the
same frames with all 478 landmarks (float32, base64) and the FAPs of the model fit under the
shipped calibrated semantics (docs/TRACKING.md §10). ``client/web/test/capture.test.js``
replays the landmarks through the JavaScript port and must reproduce the FAPs. This test keeps
the files honest: it recomputes the vectors from the real track with the current Python tracker
and compares. Regenerate after a deliberate change to the tracker with::

    FACECAST_WRITE_VECTORS=1 .venv/bin/python -m pytest -q tests/browser/test_tracking_vectors.py
"""

from __future__ import annotations

import base64
import json
import os
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from client.tracking.pipeline import track_faps
from client.tracking.sources import MEDIAPIPE_HEAD, Track, read_mediapipe, shipped_map

ROOT = Path(__file__).resolve().parents[2]
VECTORS = ROOT / "tests" / "vectors" / "tracking" / "mediapipe_single_face.json"
MODEL_VECTORS = VECTORS.with_name("mediapipe_single_face_model.json")
TRACK = Path("tracks") / "single_face_mediapipe478.npz"
FORMAT = "facecast-tracking-vectors/1"
FRAME_STEP = 3  # every third frame of the 72: the closed and the open mouth, 24 frames
TOLERANCE = 1e-6  # FAP units; both sides compute in float64


def _slice(track: Track, frames: np.ndarray) -> Track:
    # replace() keeps every reader field (up, gaze, ...) the pipeline reads.
    return replace(
        track,
        points=track.points[frames],
        head=track.head[frames],
        times=track.times[frames],
        notes=list(track.notes),
        landmarks=None if track.landmarks is None else track.landmarks[frames],
    )


def build_vectors(npz: Path) -> dict[str, Any]:
    """The vectors for the real track ``npz`` (see the module doc)."""
    with np.load(npz, allow_pickle=False) as data:
        raw = np.asarray(data["landmarks"], dtype=np.float64)
        width, height = float(data["width"]), float(data["height"])
    frames = np.arange(0, raw.shape[0], FRAME_STEP)
    track = _slice(read_mediapipe(npz), frames)
    result = track_faps(track, fit="direct")
    lmap = shipped_map("mediapipe")
    used = sorted({i for idx in lmap.points.values() for i in idx} | set(MEDIAPIPE_HEAD))
    return {
        "format": FORMAT,
        "source": f"realdata/{TRACK.as_posix()} frames {frames[0]}..{frames[-1]} step {FRAME_STEP}",
        "width": width,
        "height": height,
        "landmark_count": int(raw.shape[1]),
        "landmark_indices": used,
        # frames × len(used) × 3, normalised MediaPipe coordinates as the page receives them
        "landmarks": [[[float(c) for c in raw[f, i]] for i in used] for f in frames],
        "neutral": int(result.summary.neutral),
        "fapu0": {unit.value: value for unit, value in result.summary.fapu0.items()},
        "produced": [int(n) for n in result.summary.produced],
        "faps": [
            {str(int(n)): float(fr.values[n - 1]) for n in result.summary.produced}
            for fr in result.frames
        ],
    }


def build_model_vectors(npz: Path) -> dict[str, Any]:
    """The model fit's vectors for the real track ``npz`` (see the module doc)."""
    with np.load(npz, allow_pickle=False) as data:
        raw = np.asarray(data["landmarks"], dtype=np.float32)
        width, height = float(data["width"]), float(data["height"])
    frames = np.arange(0, raw.shape[0], FRAME_STEP)
    track = _slice(read_mediapipe(npz), frames)
    result = track_faps(track, semantics="calibrated")
    return {
        "format": FORMAT,
        "source": f"realdata/{TRACK.as_posix()} frames {frames[0]}..{frames[-1]} step {FRAME_STEP}",
        "fit": "model",
        "semantics": result.summary.semantics,
        "width": width,
        "height": height,
        "landmark_count": int(raw.shape[1]),
        # frames × 478 × 3 float32, little-endian, normalised MediaPipe coordinates
        "landmarks_f32": base64.b64encode(raw[frames].astype("<f4").tobytes()).decode("ascii"),
        "neutral": int(result.summary.neutral),
        "fapu0": {unit.value: value for unit, value in result.summary.fapu0.items()},
        "produced": [int(n) for n in result.summary.produced],
        "faps": [
            {str(int(n)): float(fr.values[n - 1]) for n in result.summary.produced}
            for fr in result.frames
        ],
    }


def _close(a: Any, b: Any, path: str = "") -> list[str]:
    """Differences between two JSON trees (floats compared within TOLERANCE)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return [f"{path}: keys {sorted(set(a) ^ set(b))} differ"]
        return [d for k in a for d in _close(a[k], b[k], f"{path}.{k}")]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: length {len(a)} != {len(b)}"]
        return [
            d
            for i, (x, y) in enumerate(zip(a, b, strict=True))
            for d in _close(x, y, f"{path}[{i}]")
        ]
    if isinstance(a, float) or isinstance(b, float):
        return [] if abs(float(a) - float(b)) <= TOLERANCE else [f"{path}: {a} != {b}"]
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]


def test_tracking_vectors_match_the_python_tracker(realdata: Path) -> None:
    fresh = build_vectors(realdata / TRACK)
    if os.environ.get("FACECAST_WRITE_VECTORS") == "1":
        VECTORS.parent.mkdir(parents=True, exist_ok=True)
        VECTORS.write_text(json.dumps(fresh, indent=None, separators=(",", ":")) + "\n")
    assert VECTORS.exists(), f"{VECTORS} is missing: regenerate it (see this module's doc)"
    stored = json.loads(VECTORS.read_text(encoding="utf-8"))
    diffs = _close(stored, fresh)
    assert not diffs, (
        f"{VECTORS.name} no longer matches the Python tracker ({len(diffs)} differences, first: "
        f"{diffs[:3]}); if the tracker changed on purpose, regenerate (see the module doc)"
    )


def test_model_vectors_match_the_python_tracker(realdata: Path) -> None:
    fresh = build_model_vectors(realdata / TRACK)
    if os.environ.get("FACECAST_WRITE_VECTORS") == "1":
        MODEL_VECTORS.write_text(json.dumps(fresh, indent=None, separators=(",", ":")) + "\n")
    assert MODEL_VECTORS.exists(), f"{MODEL_VECTORS} is missing: regenerate it (module doc)"
    stored = json.loads(MODEL_VECTORS.read_text(encoding="utf-8"))
    diffs = _close(stored, fresh)
    assert not diffs, (
        f"{MODEL_VECTORS.name} no longer matches the Python tracker ({len(diffs)} differences, "
        f"first: {diffs[:3]}); if the tracker changed on purpose, regenerate (module doc)"
    )


def test_vectors_cover_a_closed_and_an_open_mouth() -> None:
    """The slice must exercise the FAPs that matter: lips apart in some frames, not in others."""
    stored = json.loads(VECTORS.read_text(encoding="utf-8"))
    opening = [-(f["4"] + f["5"]) for f in stored["faps"]]
    assert min(opening) < 100 < 300 < max(opening), opening
