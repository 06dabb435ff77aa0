"""On-disk cache of deformation weights, keyed by everything that determines them.

The key is a SHA-256 over the algorithm version, every weights parameter (mode, angle limit,
metric, support scale) and
the exact bytes of the arrays the initialisation reads (vertices, triangles, FP vertices, masks).
Entries are ``numpy.savez`` archives read with ``allow_pickle=False`` (never pickle), written to a
temporary file and renamed into place so a crash or a concurrent writer never leaves a torn
entry. A damaged or mismatching entry is reported, ignored and rewritten.

Location: ``cache_dir`` argument, else ``$FACECAST_CACHE_DIR``, else ``./.facecast-cache/``.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from server.core.weights.compute import compute_weights
from server.core.weights.params import ALGORITHM_VERSION, Metric, Mode, ProgressFn, WeightParams
from server.core.weights.tables import Weights, WeightTable

log = logging.getLogger(__name__)

CACHE_ENV = "FACECAST_CACHE_DIR"
DEFAULT_DIR = ".facecast-cache"
_TABLE_FIELDS = ("control", "indptr", "columns", "coef", "weight", "distance")


def default_cache_dir(explicit: str | os.PathLike[str] | None = None) -> Path:
    """The cache directory: ``explicit``, else ``$FACECAST_CACHE_DIR``, else ``.facecast-cache``
    under the current directory."""
    if explicit is not None:
        return Path(explicit)
    env = os.environ.get(CACHE_ENV)
    return Path(env) if env else Path.cwd() / DEFAULT_DIR


def weights_key(
    vertices: NDArray[np.floating],
    triangles: NDArray[np.integer],
    fp_vertices: NDArray[np.integer],
    masks: NDArray[np.bool_],
    params: WeightParams,
) -> str:
    """Hex SHA-256 identifying the weights these inputs produce."""
    h = hashlib.sha256()
    metric = params.metric.value if params.metric is not None else "default"
    h.update(f"facecast-weights/{ALGORITHM_VERSION}/{params.mode.value}/{metric}/".encode())
    h.update(np.float64(params.angle_limit).tobytes())
    h.update(np.float64(params.support_scale).tobytes())
    if params.two_scale:  # absent from the key when off: existing caches stay valid
        h.update(b"two_scale/")
    for name, arr, dtype in (
        ("v", vertices, np.float64),
        ("t", triangles, np.int64),
        ("fp", fp_vertices, np.int64),
        ("m", masks, np.uint8),
    ):
        a = np.ascontiguousarray(arr, dtype=dtype)
        h.update(f"{name}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def entry_path(directory: Path, key: str) -> Path:
    return directory / f"weights-{key[:40]}.npz"


def weights_arrays(weights: Weights, key: str = "") -> dict[str, NDArray[np.generic]]:
    """``weights`` as named arrays (strings as 0-d unicode arrays): what an entry stores, and
    how :mod:`server.loading.processes` hands weights back without pickle."""
    arrays: dict[str, NDArray[np.generic]] = {
        "key": np.array(key),
        "version": np.array(ALGORITHM_VERSION),
        "mode": np.array(weights.params.mode.value),
        "angle_limit": np.array(weights.params.angle_limit),
        "metric": np.array(str(weights.params.metric)),
        "support_scale": np.array(weights.params.support_scale),
        "two_scale": np.array(weights.params.two_scale),
        "vertex_count": np.array(weights.vertex_count),
        "fp_vertices": weights.fp_vertices,
        "masks": weights.masks,
        "axis_table": weights.axis_table,
        "tables": np.array(len(weights.tables)),
    }
    for i, t in enumerate(weights.tables):
        for name in _TABLE_FIELDS:
            arrays[f"t{i}_{name}"] = getattr(t, name)
    return arrays


def weights_from_arrays(arrays: Mapping[str, NDArray[Any]]) -> Weights:
    """The inverse of :func:`weights_arrays`. Raises KeyError (a missing array), ValueError
    (inconsistent shapes, unknown mode or metric) or WeightsError (bad parameters)."""
    params = WeightParams(
        Mode(str(arrays["mode"])),
        float(arrays["angle_limit"]),
        Metric(str(arrays["metric"])),
        float(arrays["support_scale"]),
        bool(arrays["two_scale"]) if "two_scale" in arrays else False,
    )
    n = int(arrays["vertex_count"])
    tables = []
    for i in range(int(arrays["tables"])):
        fields = {name: np.asarray(arrays[f"t{i}_{name}"]) for name in _TABLE_FIELDS}
        t = WeightTable(**fields)
        if t.indptr.shape != (n + 1,) or t.columns.shape != t.coef.shape:
            raise ValueError(f"table {i} has inconsistent shapes")
        tables.append(t)
    return Weights(
        n,
        np.asarray(arrays["fp_vertices"], dtype=np.int64),
        np.asarray(arrays["masks"], dtype=np.bool_),
        params,
        tables,
        np.asarray(arrays["axis_table"], dtype=np.int64),
    )


STALE_TEMPORARY_SECONDS = 3600.0
"""A ``weights-*.tmp`` file older than this is what a writer killed mid-write left behind
(a younger one may be another server's write in progress)."""


def sweep_stale_temporaries(directory: Path, older_than: float = STALE_TEMPORARY_SECONDS) -> int:
    """Remove the stale temporary files of interrupted writes in ``directory``; their count."""
    removed = 0
    cutoff = time.time() - older_than
    for tmp in directory.glob("weights-*.tmp"):
        with contextlib.suppress(OSError):
            if tmp.stat().st_mtime < cutoff:
                tmp.unlink()
                removed += 1
    if removed:
        log.info("weights cache %s: removed %d unfinished write(s)", directory, removed)
    return removed


def save_weights(path: Path, key: str, weights: Weights) -> None:
    """Write ``weights`` atomically to ``path``."""
    arrays = weights_arrays(weights, key)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.stem, suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)  # type: ignore[arg-type]
            fh.flush()
            # On disk before the rename: after a power loss the entry is then either the
            # old one, absent, or whole, never a new name over empty blocks.
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_weights(path: Path, key: str) -> Weights | None:
    """The cached weights at ``path`` if it holds ``key``; None if absent or unusable."""
    if not path.is_file():
        return None
    try:
        # np.load leaks its file when a damaged archive fails to open: own the file here
        with path.open("rb") as fh, np.load(fh, allow_pickle=False) as z:
            if str(z["key"]) != key or int(z["version"]) != ALGORITHM_VERSION:
                log.warning("weights cache %s does not match its key; recomputing", path)
                return None
            return weights_from_arrays(z)
    except Exception as exc:
        # Whatever is wrong with the file, the weights can be computed again and the entry
        # rewritten; a damaged cache must never keep a face from loading.
        log.warning("weights cache %s is unreadable (%r); recomputing", path, exc)
        return None


def cached_weights(
    vertices: NDArray[np.floating],
    triangles: NDArray[np.integer],
    fp_vertices: NDArray[np.integer],
    masks: NDArray[np.bool_],
    params: WeightParams,
    cache_dir: str | os.PathLike[str] | None = None,
    progress: ProgressFn | None = None,
) -> tuple[Weights, bool]:
    """Weights from the cache, or computed and stored. Returns (weights, was_cached).

    A cache directory that cannot be written is logged and skipped: weights are still returned.
    """
    directory = default_cache_dir(cache_dir)
    key = weights_key(vertices, triangles, fp_vertices, masks, params)
    path = entry_path(directory, key)
    hit = load_weights(path, key)
    if hit is not None:
        return hit, True
    weights = compute_weights(vertices, triangles, fp_vertices, masks, params, progress)
    try:
        save_weights(path, key, weights)
    except OSError as exc:
        log.warning("cannot write the weights cache %s (%s); continuing without it", path, exc)
    return weights, False
