"""Feature-point work on an uploaded face, run by a weights child (or a loading thread):
tagging a face that came without an FDP (:func:`tag_upload`, ``fdp auto``), and the weights of a
face under a new FDP (:func:`weights_job`): the heat-map of one point under a draft, which the
page shows while the user drags a point, and the weights of the face rebuilt once it is saved.

Both compute with the weights cache, so the face built once the draft is saved reads the
weights the preview computed.
"""

from __future__ import annotations

import importlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from server.loading.pipe import ProgressFn

if TYPE_CHECKING:
    from server.core.mesh import Mesh

log = logging.getLogger(__name__)

AUTO_FDP_NAME = "fdp.json"
"""The FDP ``fdp auto`` writes into an upload's folder."""
AUTO_MESH_NAME = "mesh.auto.obj"
"""The mesh copy it writes beside it when the mouth or eyes were opened or the head turned."""


@dataclass
class TaggedUpload:
    """What :func:`tag_upload` wrote: the mesh to build the face from (the upload, or the
    opened/turned copy, whose ``source`` is its file) and its FDP."""

    mesh: Mesh
    mesh_path: Path
    fdp_path: Path
    notes: list[str] = field(default_factory=list)


def detector_factory(spec: str) -> Callable[[], Any]:
    """The function named by ``spec`` (``"module:qualname"``)."""
    module, _, name = spec.partition(":")
    target: Any = importlib.import_module(module)
    for part in name.split("."):
        target = getattr(target, part)
    if not callable(target):
        raise TypeError(f"{spec} is not callable")
    return target  # type: ignore[no-any-return]


def tag_upload(mesh_path: Path, detector: str, progress: ProgressFn | None = None) -> TaggedUpload:
    """Tag the mesh at ``mesh_path`` (:func:`server.core.fdp.auto.pipeline.auto_tag` with the
    detector ``detector`` names) and write :data:`AUTO_FDP_NAME` beside it, plus the mesh copy
    (:data:`AUTO_MESH_NAME`, with its texture) when one is needed.

    Raises :class:`~server.errors.FdpError` when no face can be found reliably, the mesh's
    own errors, or the detector's (the vision extra missing: its message says how to install).
    """
    from server.core.fdp.auto.output import auto_fdp
    from server.core.fdp.auto.pipeline import auto_tag
    from server.core.fdp.facecast_json import dump_json
    from server.core.mesh import load_mesh, write_obj

    t0 = time.perf_counter()
    mesh = load_mesh(mesh_path)
    t1 = time.perf_counter()
    with detector_factory(detector)() as face_mesh:
        t2 = time.perf_counter()
        result = auto_tag(mesh, face_mesh.landmarks, progress)
    output = auto_fdp(mesh, result, mesh_path.name)
    target, target_path = mesh, mesh_path
    if output.mesh is not None:
        target_path = mesh_path.with_name(AUTO_MESH_NAME)
        write_obj(output.mesh, target_path, material=True)
        output.raw.mesh = target_path.name
        target = output.mesh
        target.source = str(target_path)
    fdp_path = mesh_path.with_name(AUTO_FDP_NAME)
    fdp_path.write_text(dump_json(output.raw), encoding="utf-8")
    stages = {
        "load_s": t1 - t0,
        "detector_s": t2 - t1,
        **{f"{k}_s": v for k, v in result.seconds.items()},
    }
    stages["total_s"] = time.perf_counter() - t0
    log.info("face tagged %s", " ".join(f"{k}={v:.2f}" for k, v in stages.items()))
    return TaggedUpload(target, target_path, fdp_path, list(output.notes))


def mesh_args(mesh: Mesh) -> tuple[bytes, bytes]:
    """A parsed mesh as :func:`weights_job`'s first arguments: (V, 3) float64 and (F, 3) int64
    little-endian bytes (a child gets them in milliseconds; parsing the file again would take
    seconds at 100k vertices)."""
    vertices = np.ascontiguousarray(mesh.vertices, dtype="<f8").tobytes()
    return vertices, np.ascontiguousarray(mesh.faces, dtype="<i8").tobytes()


def weights_job(
    vertices: bytes,
    faces: bytes,
    fdp_text: str,
    mode: str,
    cache_dir: str | None,
    label: str | None = None,
    progress: ProgressFn | None = None,
) -> bytes:
    """The weights of the mesh :func:`mesh_args` packed under the FDP ``fdp_text``
    (``facecast-fdp/1`` JSON), through the weights cache. With ``label``: (V,) little-endian
    float32 bytes, that feature point's heat-map as ``GET /api/meshes/{id}/weights/{label}``
    gives it (the draft's preview); without: the weights arrays
    (:func:`server.core.cache.weights_arrays`, packed), for the face built with the FDP."""
    from server.core.cache import weights_arrays
    from server.core.face import Face, face_weights
    from server.core.fdp.facecast_json import parse_json
    from server.core.fdp.model import resolve_fdp
    from server.core.mesh import Mesh
    from server.core.weights.params import Mode, WeightParams
    from server.loading.pipe import pack_arrays

    mesh = Mesh(
        np.frombuffer(vertices, dtype="<f8").reshape(-1, 3),
        np.frombuffer(faces, dtype="<i8").reshape(-1, 3),
        source="the uploaded mesh",
    )
    fdp = resolve_fdp(parse_json(fdp_text, "the FDP"), mesh)
    params = WeightParams(Mode.parse(mode))
    cache = None if cache_dir is None else Path(cache_dir)
    weights, cached = face_weights(
        mesh, fdp, params, cache_dir=cache, use_cache=True, progress=progress
    )
    if label is None:
        return pack_arrays({"weights_cached": cached}, weights_arrays(weights))
    face = Face.from_parts(mesh, fdp, mode=mode, weights=weights, weights_cached=cached)
    return np.ascontiguousarray(face.fp_weights(label), dtype="<f4").tobytes()
