"""Tracked faces for ``facecast bench fidelity``: reading a MediaPipe track, aligning its frames
to the canonical face, picking the neutral frame, and the tracking noise floor.

The demo face is MediaPipe's canonical face, and MediaPipe's tracker reports its landmarks in the
same vertex index space, so the aligned landmarks are ground truth for every vertex.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from server.errors import BenchError

Array = NDArray[np.float64]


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
    """Read the ``.npz`` layout of MediaPipe FaceMesh tracks (``_TRACK_LAYOUT``).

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
        with path.open("rb") as fh, np.load(fh, allow_pickle=False) as data:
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
