"""Readers that turn tracker output into one :class:`Track` shape (docs/TRACKING.md §1).

Kinds:

* ``c3d``: motion-capture markers (ezc3d), named through a marker map JSON::

      {"markers": {"LLIPC": "8.3", "RLIPC": "8.4", ...},
       "head": ["LHEAD", "RHEAD", "FHEAD", ...],
       "units": "mm"}

  ``markers`` maps C3D point labels (an exact label, or the part after ``Subject:``) to
  feature points; ``head`` lists rigid head markers (at least three, not on one line) and
  may repeat labels of ``markers``; ``units`` is what the numbers mean when the file does not
  say (``POINT:UNITS`` wins); optional ``"up"`` (``"+z"`` for a z-up lab, or ``[x, y, z]``)
  is the lab direction of the performer's up, otherwise it is inferred from the face.
  Missing samples (NaN, negative residual, or all-zero coordinates, as Vicon writes gaps)
  become NaN.
* ``mediapipe``: an ``.npz`` with ``landmarks`` (frames × 468/478 × 3; x, y normalised to the
  image width/height with y down, z in x's scale and negative towards the camera; NaN rows
  where no face), ``fps``, ``width``, ``height``. Landmarks go through the shipped
  ``mediapipe_fdp_map.tsv`` (verified against the canonical mesh: +x = face's left).
* ``openface``: an OpenFace 2 CSV (``X_0..X_67``, ``Y_*``, ``Z_*`` in mm, camera axes x right,
  y down, z away from the camera; ``success`` 0 = no face) through ``openface68_fdp_map.tsv``
  (iBUG-68 indices).

Both landmark trackers see the face from the camera. A face looking into the camera has its
own left on the *image's right*, i.e. at camera +x, so the face axes (+x the face's left, +y
up, +z towards the camera) are camera ``(x, −y, −z)``: a 180° turn about x, a proper rotation.
MediaPipe's normalised coordinates are first scaled to pixels (x·width, y·height, z·width) so
that the three axes share one unit. ``R0`` (:func:`~client.tracking.faps_from_points.face_axes`)
then takes the face's left-right line from the neutral frame and the image's up as up, so a
neutral head turned or tilted in the picture is corrected, and its pitch is the camera's.

Both trackers are monocular: their per-landmark depth is a shape-model guess, so they get
``use_depth=False`` (FAPs along z such as thrust_jaw are not produced). MediaPipe's pixel
coordinates also change scale as the face moves in depth, so its head fit is a similarity
(``with_scale=True``). OpenFace's 3-D landmarks are already metric (mm, camera space), so its
fit stays rigid: fitting a scale as well let the blinks in ``OpenFace_Test.csv`` (its eye
corners are head points) shrink the whole face and fake a jaw drop of ~4 mm.

A landmark map (``--map``) is either a TSV like the shipped ones (``fp``, landmark column,
``confidence``, ``note``; a landmark cell may be ``43+44`` for the centroid of several
landmarks; rows whose fp is ``head`` list the rigid points) or a marker-map JSON whose labels
are landmark indices (``{"markers": {"152": "2.1", "43+44": "3.1"}, "head": ["168", "6"]}``).
"""

from __future__ import annotations

import csv
import json
import math
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from client.errors import TrackingError
from protocol.errors import TableError
from protocol.feature_points import FeaturePoint
from protocol.files import os_error_reason

Kind = Literal["c3d", "mediapipe", "openface"]
KINDS: tuple[Kind, ...] = ("c3d", "mediapipe", "openface")

Array = NDArray[np.float64]

# Rigid points for the head fit: forehead, glabella, the nasal dorsum down to 197, temples
# and the inner eye corners. Left out on purpose: the lower nose (4, 5, 195), which a smile's
# upper-lip raise drags up, and the outer eye corners (33, 263), which a squint moves. On the
# real py-feat clip this lowers the fit residual (1.26 -> 1.1 px) without changing the lip FAPs.
MEDIAPIPE_HEAD: tuple[int, ...] = (
    10, 151, 9, 8, 168, 6, 197,  # midline: forehead .. nasal dorsum
    133, 362,  # inner eye corners
    54, 284, 103, 332, 21, 251, 127, 356,  # forehead sides, temples
)  # fmt: skip
# iBUG-68: nose bridge 27-30 and the four eye corners (the jaw contour slides with the jaw).
OPENFACE_HEAD: tuple[int, ...] = (27, 28, 29, 30, 36, 39, 42, 45)

# MediaPipe's refined iris landmarks (refine_landmarks=True): 468-472 and 473-477, centre first.
MEDIAPIPE_IRIS = range(468, 478)
_PUPILS = (FeaturePoint.parse("3.5"), FeaturePoint.parse("3.6"))

# Face axes from camera axes: (x, y, z) -> (x, -y, -z).
_CAMERA_TO_FACE = np.array([1.0, -1.0, -1.0])
# The image's up after that conversion: the neutral face is upright in the picture.
_IMAGE_UP = np.array([0.0, 1.0, 0.0])


@dataclass(slots=True)
class Track:
    """Tracked points of one take, before any FAP logic.

    Attributes:
        kind: reader that produced it.
        source: file the data came from.
        labels: the K feature points, row order of ``points``.
        points: (F, K, 3) float64, capture units (``units``), NaN = not seen.
        head: (F, H, 3) float64 rigid head points, NaN = not seen.
        head_names: the H head point names (marker labels or landmark indices).
        times: (F,) float64 capture time in seconds from the first frame.
        fps: nominal frame rate.
        units: e.g. ``"mm"`` or ``"px"``.
        with_scale: fit a similarity scale per frame (image-space trackers).
        use_depth: produce FAPs along z.
        up: (3,) a capture-space direction known to be the face's up, or None to infer it
            from the neutral face (see ``faps_from_points.face_axes``).
        gaze: the pupil FPs (3.5/3.6) are tracked irises that follow the eyeballs' rotation
            (MediaPipe's refined iris landmarks 468-477), so eyeball FAPs 23-26 can be measured.
        notes: reader remarks for the summary (dropped map entries, unit mismatches).
        landmarks: (F, N, 3) float64 every landmark (face axes of the camera, capture units)
            when the tracker reports the canonical face's vertices (MediaPipe: N = 468 or
            478), for the model fit over all of them (docs/TRACKING.md §10); else None.
    """

    kind: str
    source: str
    labels: tuple[FeaturePoint, ...]
    points: Array
    head: Array
    head_names: tuple[str, ...]
    times: Array
    fps: float
    units: str
    with_scale: bool = False
    use_depth: bool = True
    up: Array | None = None
    gaze: bool = False
    notes: list[str] = field(default_factory=list)
    landmarks: Array | None = None

    def __len__(self) -> int:
        return int(self.points.shape[0])


# ---------------------------------------------------------------------------------------------
# Maps


@dataclass(frozen=True, slots=True)
class MarkerMap:
    """Names -> feature points, plus the rigid head names (see the module doc)."""

    markers: dict[str, FeaturePoint]
    head: tuple[str, ...]
    units: str = "mm"
    up: tuple[float, float, float] | None = None
    source: str = "<map>"

    @classmethod
    def from_json(cls, data: Any, source: str = "<map>") -> MarkerMap:
        if not isinstance(data, dict):
            raise TrackingError(
                f"{source}: a marker map is a JSON object with 'markers' and 'head'"
            )
        raw = data.get("markers")
        head = data.get("head", [])
        units = data.get("units", "mm")
        if not isinstance(raw, dict) or not raw:
            raise TrackingError(f"{source}: 'markers' must map marker labels to FP labels")
        if not isinstance(head, list) or not all(isinstance(h, str) for h in head):
            raise TrackingError(f"{source}: 'head' must be a list of marker labels")
        if not isinstance(units, str):
            raise TrackingError(f"{source}: 'units' must be a string such as \"mm\"")
        up = _parse_up(data.get("up"), source)
        markers: dict[str, FeaturePoint] = {}
        seen: dict[FeaturePoint, str] = {}
        for label, fp_label in raw.items():
            try:
                fp = FeaturePoint.parse(str(fp_label))
            except TableError as exc:
                raise TrackingError(f"{source}: markers[{label!r}]: {exc}") from None
            if fp in seen:
                raise TrackingError(
                    f"{source}: markers {seen[fp]!r} and {label!r} are both mapped to FP {fp}"
                )
            seen[fp] = str(label)
            markers[str(label)] = fp
        return cls(markers, tuple(head), units, up, source)

    @classmethod
    def load(cls, path: str | Path) -> MarkerMap:
        p = Path(path)
        try:
            data = json.loads(p.read_text(encoding="utf-8"))
        except OSError as exc:
            reason = os_error_reason(exc)
            raise TrackingError(f"{p}: cannot read the marker map: {reason}") from None
        except UnicodeDecodeError:
            raise TrackingError(
                f"{p}: not a text (UTF-8 JSON) map file; --map takes a marker map such as "
                '{"markers": {"LABEL": "8.3", ...}, "head": [...], "units": "mm"}'
            ) from None
        except json.JSONDecodeError as exc:
            raise TrackingError(f"{p}:{exc.lineno}: not valid JSON: {exc.msg}") from None
        return cls.from_json(data, str(p))


@dataclass(frozen=True, slots=True)
class LandmarkMap:
    """Feature point -> landmark indices (averaged), and the rigid head landmarks."""

    points: dict[FeaturePoint, tuple[int, ...]]
    head: tuple[int, ...]
    source: str

    @classmethod
    def from_marker_map(cls, mm: MarkerMap) -> LandmarkMap:
        points = {fp: _parse_indices(label, mm.source) for label, fp in mm.markers.items()}
        head = tuple(i for h in mm.head for i in _parse_indices(h, mm.source))
        return cls(dict(sorted(points.items())), head, mm.source)

    @classmethod
    def from_tsv(cls, text: str, source: str, default_head: Sequence[int] = ()) -> LandmarkMap:
        points: dict[FeaturePoint, tuple[int, ...]] = {}
        head: list[int] = []
        rows = [r for r in text.splitlines() if r.strip() and not r.lstrip().startswith("#")]
        for lineno, row in enumerate(rows[1:], start=2):
            cells = row.split("\t")
            if len(cells) < 2:
                raise TrackingError(f"{source}:{lineno}: expected 'fp<TAB>landmark', got {row!r}")
            label, cell = cells[0].strip(), cells[1].strip()
            where = f"{source}:{lineno}"
            if label == "head":
                head.extend(_parse_indices(cell, where))
                continue
            try:
                fp = FeaturePoint.parse(label)
            except TableError as exc:
                raise TrackingError(f"{where}: {exc}") from None
            if fp in points:
                raise TrackingError(f"{where}: FP {fp} is mapped twice")
            points[fp] = _parse_indices(cell, where)
        return cls(dict(sorted(points.items())), tuple(head) or tuple(default_head), source)

    @classmethod
    def load(cls, path: str | Path, default_head: Sequence[int] = ()) -> LandmarkMap:
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            reason = os_error_reason(exc)
            raise TrackingError(f"{p}: cannot read the landmark map: {reason}") from None
        except UnicodeDecodeError:
            raise TrackingError(
                f"{p}: not a text (UTF-8 JSON/TSV) map file; --map takes a landmark TSV like "
                "the shipped ones (fp<TAB>landmark) or a marker-map JSON"
            ) from None
        if p.suffix.lower() == ".json":
            try:
                data = json.loads(text)
            except json.JSONDecodeError as exc:
                raise TrackingError(f"{p}:{exc.lineno}: not valid JSON: {exc.msg}") from None
            lm = cls.from_marker_map(MarkerMap.from_json(data, str(p)))
            return lm if lm.head else cls(lm.points, tuple(default_head), lm.source)
        return cls.from_tsv(text, str(p), default_head)


_AXES = {"x": 0, "y": 1, "z": 2}


def _parse_up(value: Any, source: str) -> tuple[float, float, float] | None:
    """``"+z"`` / ``"-y"`` / ``[0, 0, 1]`` -> a direction; None when absent."""
    if value is None:
        return None
    if isinstance(value, str):
        text = value.strip().lower()
        sign = -1.0 if text.startswith("-") else 1.0
        axis = _AXES.get(text.lstrip("+-"))
        if axis is not None and len(text.lstrip("+-")) == 1:
            v = [0.0, 0.0, 0.0]
            v[axis] = sign
            return (v[0], v[1], v[2])
    elif (
        isinstance(value, list)
        and len(value) == 3
        and all(isinstance(c, int | float) and not isinstance(c, bool) for c in value)
        and any(c != 0 for c in value)
    ):
        return (float(value[0]), float(value[1]), float(value[2]))
    raise TrackingError(
        f'{source}: \'up\' must be an axis such as "+z" or "-y", or a vector [x, y, z]; '
        f"got {value!r}"
    )


def _parse_indices(cell: str, where: str) -> tuple[int, ...]:
    parts = [c.strip() for c in str(cell).split("+")]
    if not parts or not all(c.isdigit() for c in parts):
        raise TrackingError(
            f"{where}: landmark {cell!r} is not an index or a sum of indices such as '43+44'"
        )
    return tuple(int(c) for c in parts)


def shipped_map(kind: Literal["mediapipe", "openface"]) -> LandmarkMap:
    """The FP map shipped with the package for a landmark tracker."""
    name = "mediapipe_fdp_map.tsv" if kind == "mediapipe" else "openface68_fdp_map.tsv"
    head = MEDIAPIPE_HEAD if kind == "mediapipe" else OPENFACE_HEAD
    text = resources.files(__package__ or "client.tracking").joinpath(name).read_text("utf-8")
    return LandmarkMap.from_tsv(text, name, head)


def _gather(
    landmarks: Array, lmap: LandmarkMap, notes: list[str]
) -> tuple[tuple[FeaturePoint, ...], Array, Array, tuple[str, ...]]:
    """FP and head arrays from (F, N, 3) landmarks; entries beyond N are dropped with a note."""
    n = landmarks.shape[1]
    labels: list[FeaturePoint] = []
    columns: list[Array] = []
    dropped: list[str] = []
    for fp, idx in lmap.points.items():
        if max(idx) >= n:
            dropped.append(str(fp))
            continue
        labels.append(fp)
        columns.append(landmarks[:, list(idx), :].mean(axis=1))
    if dropped:
        notes.append(
            f"{len(dropped)} FPs need landmarks beyond the {n} tracked ones and are dropped: "
            + ", ".join(dropped)
        )
    head_idx = [i for i in lmap.head if i < n]
    if len(head_idx) < len(lmap.head):
        notes.append(f"{len(lmap.head) - len(head_idx)} head landmarks are beyond the {n} tracked")
    if not labels:
        raise TrackingError(f"{lmap.source}: no mapped landmark exists in a {n}-landmark track")
    points = np.stack(columns, axis=1) if columns else np.zeros((landmarks.shape[0], 0, 3))
    head = landmarks[:, head_idx, :]
    return tuple(labels), points, head, tuple(str(i) for i in head_idx)


# ---------------------------------------------------------------------------------------------
# C3D


def _c3d_labels(params: Mapping[str, Any]) -> list[str]:
    point = params["POINT"]
    labels = list(point["LABELS"]["value"])
    for extra in ("LABELS2", "LABELS3", "LABELS4"):  # C3D splits > 255 labels across groups
        if extra in point:
            labels.extend(point[extra]["value"])
    return [str(x).strip() for x in labels]


def read_c3d(path: str | Path, marker_map: MarkerMap) -> Track:
    """Markers of a C3D file named through ``marker_map``; raises :class:`TrackingError`."""
    import ezc3d

    p = Path(path)
    if not p.is_file():
        raise TrackingError(f"{p}: no such C3D file")
    try:
        c3d = ezc3d.c3d(str(p))
    except Exception as exc:  # ezc3d raises bare RuntimeError/IOError on malformed files
        raise TrackingError(f"{p}: not a readable C3D file ({exc})") from None
    data = np.asarray(c3d["data"]["points"], dtype=np.float64)  # (4, N, F)
    labels = _c3d_labels(c3d["parameters"])
    if data.shape[1] == 0 or not labels:
        raise TrackingError(
            f"{p}: the C3D file has no marker points (POINT:USED = 0; it carries only "
            f"{c3d['header']['analogs']['size']} analog channels): record face markers "
            "or pick another take"
        )
    pts = np.transpose(data[:3], (2, 1, 0)).copy()  # (F, N, 3)
    residuals = np.asarray(c3d["data"]["meta_points"]["residuals"], dtype=np.float64)
    if residuals.shape == (1, pts.shape[1], pts.shape[0]):
        pts[residuals[0].T < 0.0] = np.nan
    pts[np.all(pts == 0.0, axis=2)] = np.nan

    def column(name: str) -> int | None:
        if name in labels:
            return labels.index(name)
        suffixed = [i for i, lab in enumerate(labels) if lab.split(":")[-1] == name]
        return suffixed[0] if len(suffixed) == 1 else None

    notes: list[str] = []
    fp_labels: list[FeaturePoint] = []
    fp_cols: list[int] = []
    missing: list[str] = []
    for name, fp in sorted(marker_map.markers.items(), key=lambda kv: kv[1]):
        col = column(name)
        if col is None:
            missing.append(name)
            continue
        fp_labels.append(fp)
        fp_cols.append(col)
    if missing:
        notes.append(f"markers not in the file: {', '.join(missing)}")
    if not fp_labels:
        raise TrackingError(
            f"{p}: none of the {len(marker_map.markers)} mapped markers is in the file "
            f"(labels there: {', '.join(labels[:12])}{' ...' if len(labels) > 12 else ''})"
        )
    head_cols = [c for c in (column(h) for h in marker_map.head) if c is not None]
    head_names = tuple(h for h in marker_map.head if column(h) is not None)
    if len(head_cols) < 3:
        raise TrackingError(
            f"{p}: {len(head_cols)} of the map's head markers {list(marker_map.head)} are in the "
            "file; the head fit needs at least 3 rigid markers"
        )
    point_params = c3d["parameters"]["POINT"]
    rate = float(np.asarray(point_params["RATE"]["value"]).ravel()[0])
    if not (math.isfinite(rate) and rate > 0):
        raise TrackingError(f"{p}: POINT:RATE = {rate} is not a frame rate")
    file_units = [str(u) for u in point_params.get("UNITS", {}).get("value", [])]
    units = file_units[0] if file_units else marker_map.units
    if file_units and file_units[0] != marker_map.units:
        notes.append(f"the file says {file_units[0]}, the map {marker_map.units}: using the file's")
    frames = pts.shape[0]
    return Track(
        kind="c3d",
        source=str(p),
        labels=tuple(fp_labels),
        points=pts[:, fp_cols, :],
        head=pts[:, head_cols, :],
        head_names=head_names,
        times=np.arange(frames, dtype=np.float64) / rate,
        fps=rate,
        units=units,
        up=None if marker_map.up is None else np.array(marker_map.up),
        notes=notes,
    )


# ---------------------------------------------------------------------------------------------
# MediaPipe


_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # a zip's first entry, or an empty archive
# What the file probably is, by extension, and the command that reads it.
_OTHER_KINDS = {".csv": "openface", ".c3d": "c3d"}


def _check_npz(p: Path) -> None:
    """Refuse a file that is not a zip archive before numpy guesses it is a pickle."""
    try:
        with p.open("rb") as fh:
            magic = fh.read(4)
    except OSError as exc:
        reason = os_error_reason(exc)
        raise TrackingError(f"{p}: cannot read the MediaPipe track: {reason}") from None
    if magic in _ZIP_MAGIC:
        return
    kind = _OTHER_KINDS.get(p.suffix.lower())
    hint = f" (for a {p.suffix} file use `facecast track {kind}`)" if kind else ""
    what = "an empty file" if not magic else "not an .npz archive"
    raise TrackingError(
        f"{p}: {what}; expected a MediaPipe FaceMesh track (an .npz with landmarks, fps, "
        f"width, height){hint}"
    )


def read_mediapipe(path: str | Path, landmark_map: LandmarkMap | None = None) -> Track:
    """A MediaPipe Face Mesh ``.npz`` track (see the module doc)."""
    p = Path(path)
    _check_npz(p)
    try:
        # np.load leaks its file when a damaged archive fails to open: own the file here
        with p.open("rb") as fh, np.load(fh, allow_pickle=False) as npz:
            missing = [k for k in ("landmarks", "fps", "width", "height") if k not in npz.files]
            if missing:
                raise TrackingError(
                    f"{p}: a MediaPipe track needs the keys landmarks, fps, width, height; "
                    f"missing {missing}"
                )
            raw = np.asarray(npz["landmarks"], dtype=np.float64)
            fps = float(npz["fps"])
            width, height = float(npz["width"]), float(npz["height"])
            stamps = (
                np.asarray(npz["timestamps"], dtype=np.float64)
                if "timestamps" in npz.files
                else None
            )
    except OSError as exc:
        raise TrackingError(f"{p}: cannot read the MediaPipe track: {exc}") from None
    except (EOFError, zipfile.BadZipFile) as exc:
        raise TrackingError(f"{p}: a damaged or truncated .npz archive ({exc})") from None
    except ValueError as exc:  # np.load refuses object arrays without allow_pickle
        raise TrackingError(
            f"{p}: the .npz holds pickled (object) arrays, which are not loaded for safety; "
            f"save landmarks, fps, width and height as numeric arrays ({exc})"
        ) from None
    return mediapipe_track(
        raw, fps, width, height, source=str(p), landmark_map=landmark_map, timestamps=stamps
    )


def mediapipe_track(
    raw: Array,
    fps: float,
    width: float,
    height: float,
    *,
    source: str,
    landmark_map: LandmarkMap | None = None,
    timestamps: Array | None = None,
) -> Track:
    """A :class:`Track` from MediaPipe landmarks ((F, 468 or 478, 3), normalised image
    coordinates, NaN rows where no face) of a ``width`` × ``height`` video; ``timestamps``
    (F,) seconds keep a variable frame rate's real timing (default i / fps)."""
    if raw.ndim != 3 or raw.shape[2] != 3 or raw.shape[1] < 468:
        raise TrackingError(
            f"{source}: landmarks must be frames x 468 (or 478) x 3, got {raw.shape}"
        )
    if not (fps > 0 and width > 0 and height > 0):
        raise TrackingError(f"{source}: fps={fps}, width={width}, height={height} must be positive")
    times = np.arange(raw.shape[0], dtype=np.float64) / fps
    if timestamps is not None:
        stamps = np.asarray(timestamps, dtype=np.float64).reshape(-1)
        if stamps.shape != times.shape or not np.all(np.isfinite(stamps)):
            raise TrackingError(f"{source}: timestamps must be {len(times)} finite seconds")
        times = stamps - stamps[0] if len(stamps) else stamps
    # Pixels in all three axes (z is in x's normalised scale), then camera -> face axes.
    lm = raw * np.array([width, height, width]) * _CAMERA_TO_FACE
    lmap = landmark_map or shipped_map("mediapipe")
    notes: list[str] = []
    labels, points, head, head_names = _gather(lm, lmap, notes)
    # Only an iris landmark turns with the eyeball; a pupil placed between the eye corners
    # (a custom map, or the canonical-mesh convention) would report a fixed gaze.
    pupils = [fp for fp in _PUPILS if fp in labels]
    gaze = bool(pupils) and all(all(i in MEDIAPIPE_IRIS for i in lmap.points[fp]) for fp in pupils)
    return Track(
        kind="mediapipe",
        source=source,
        labels=labels,
        points=points,
        head=head,
        head_names=head_names,
        times=times,
        fps=fps,
        units="px",
        with_scale=True,
        use_depth=False,
        up=_IMAGE_UP.copy(),
        gaze=gaze,
        notes=notes,
        landmarks=lm,
    )


# ---------------------------------------------------------------------------------------------
# OpenFace


def read_openface(path: str | Path, landmark_map: LandmarkMap | None = None) -> Track:
    """An OpenFace 2 CSV (3-D landmarks ``X_i, Y_i, Z_i`` in mm; see the module doc)."""
    p = Path(path)
    try:
        with p.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        reason = os_error_reason(exc)
        raise TrackingError(f"{p}: cannot read the OpenFace CSV: {reason}") from None
    except UnicodeDecodeError:
        raise TrackingError(f"{p}: not a text CSV file") from None
    if len(rows) < 2:
        raise TrackingError(f"{p}: the OpenFace CSV has no frames")
    header = [h.strip() for h in rows[0]]
    col = {name: i for i, name in enumerate(header)}
    n = 0
    while f"X_{n}" in col and f"Y_{n}" in col and f"Z_{n}" in col:
        n += 1
    if n == 0:
        raise TrackingError(
            f"{p}:1: no 3-D landmark columns X_0, Y_0, Z_0 (run OpenFace with -3Dfp or "
            "FeatureExtraction's default outputs)"
        )
    frames = len(rows) - 1
    lm = np.full((frames, n, 3), np.nan)
    times = np.full(frames, np.nan)
    cols = np.array([[col[f"{a}_{i}"] for a in "XYZ"] for i in range(n)])
    success = col.get("success")
    stamp = col.get("timestamp")
    for f, row in enumerate(rows[1:]):
        lineno = f + 2
        if len(row) < len(header):
            raise TrackingError(f"{p}:{lineno}: {len(row)} columns, the header has {len(header)}")
        try:
            if stamp is not None:
                times[f] = float(row[stamp])
            if success is not None and float(row[success]) < 0.5:
                continue
            values = np.array([float(row[c]) for c in cols.ravel()]).reshape(n, 3)
        except ValueError as exc:
            raise TrackingError(f"{p}:{lineno}: not a number ({exc})") from None
        lm[f] = values
    notes: list[str] = []
    measured = measured_fps(times)
    fps = measured if measured is not None else 30.0
    if stamp is None or not np.all(np.isfinite(times)):
        times = np.arange(frames, dtype=np.float64) / fps
        notes.append("no usable timestamp column: frames spaced at 30 fps")
    else:
        times = times - times[0]
    lm *= _CAMERA_TO_FACE
    lmap = landmark_map or shipped_map("openface")
    labels, points, head, head_names = _gather(lm, lmap, notes)
    return Track(
        kind="openface",
        source=str(p),
        labels=labels,
        points=points,
        head=head,
        head_names=head_names,
        times=times,
        fps=fps,
        units="mm",
        with_scale=False,
        use_depth=False,
        up=_IMAGE_UP.copy(),
        notes=notes,
    )


FPS_SNAP_TOLERANCE = 5e-4
"""Relative distance within which a measured rate is taken to be a nominal one (30, 29.97).

Half the 0.1 % between 30 and 29.97, so the two stay apart; ms-rounded timestamps over a
second or more are closer than that."""


def nominal_fps(rate: float) -> float:
    """A measured frame rate as the camera meant it.

    ``1 / period`` of real timestamps is never exact (``1 / 0.001`` comes out as
    999.9999999999991): within :data:`FPS_SNAP_TOLERANCE` of an integer rate, or of an NTSC
    rate ``n · 1000/1001`` (29.97, 59.94, 23.976), the nominal rate is returned; anything else
    is rounded to 3 decimals. The rate stays a float here (29.97 is a real rate); only the
    ``.fap`` header needs an integer, which the writer rounds and reports.
    """
    if not (math.isfinite(rate) and rate > 0):
        raise TrackingError(f"frame rate {rate!r} is not a positive number")
    candidates = (float(round(rate)), round(rate * 1.001) / 1.001)
    best = min(candidates, key=lambda c: abs(c - rate))
    if best > 0 and abs(best - rate) <= FPS_SNAP_TOLERANCE * rate:
        return best
    return round(rate, 3) or rate


def measured_fps(times: Array) -> float | None:
    """The nominal frame rate of capture ``times`` (seconds), or None when they give none.

    The period is the median frame interval, which ignores dropped frames. When no interval
    is a gap (all within half a period of the median), the mean period over the whole take
    is used instead: trackers print times rounded to the millisecond, so at 30 fps single
    intervals read 0.033 or 0.034 s (30.3 or 29.4 fps) while the whole span is exact.
    """
    t = np.asarray(times, dtype=np.float64)
    dt = np.diff(t)
    ok = np.isfinite(dt) & (dt > 0)
    if not ok.any():
        return None
    period = float(np.median(dt[ok]))
    if bool(np.all(ok)) and bool(np.all(np.abs(dt - period) <= 0.5 * period)):
        period = float((t[-1] - t[0]) / (t.size - 1))
    return nominal_fps(1.0 / period)


def read_track(kind: str, path: str | Path, map_path: str | Path | None = None) -> Track:
    """Dispatch on ``kind`` (``c3d`` needs ``map_path``)."""
    if kind == "c3d":
        if map_path is None:
            raise TrackingError(
                "a C3D track needs --map MAP.json naming its markers "
                '({"markers": {"LABEL": "8.3", ...}, "head": [...], "units": "mm"})'
            )
        return read_c3d(path, MarkerMap.load(map_path))
    if kind == "mediapipe":
        lmap = LandmarkMap.load(map_path, MEDIAPIPE_HEAD) if map_path else None
        return read_mediapipe(path, lmap)
    if kind == "openface":
        lmap = LandmarkMap.load(map_path, OPENFACE_HEAD) if map_path else None
        return read_openface(path, lmap)
    raise TrackingError(f"unknown track kind {kind!r}: use one of {', '.join(KINDS)}")
