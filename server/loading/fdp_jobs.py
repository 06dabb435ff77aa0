"""Feature-point work on an uploaded face, run by a weights child (or a loading thread):
tagging a face that came without an FDP (:func:`tag_upload`, ``fdp auto``), and the heat-map of
one feature point under a draft FDP (:func:`preview_weights_job`), which the page shows while
the user drags a point, before the FDP is saved.

Both compute with the weights cache, so the face built once the draft is saved reads the
weights the preview computed.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from server.loading.pipe import ProgressFn

if TYPE_CHECKING:
    from server.core.mesh import Mesh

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

    mesh = load_mesh(mesh_path)
    with detector_factory(detector)() as face_mesh:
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
    return TaggedUpload(target, target_path, fdp_path, list(output.notes))


def preview_weights_job(
    mesh_path: str,
    fdp_text: str,
    label: str,
    mode: str,
    cache_dir: str | None,
    progress: ProgressFn | None = None,
) -> bytes:
    """(V,) little-endian float32 bytes: the heat-map of feature point ``label`` (as
    ``GET /api/meshes/{id}/weights/{label}`` gives it) on the mesh at ``mesh_path`` under the
    draft FDP ``fdp_text`` (``facecast-fdp/1`` JSON). The weights go to the cache."""
    from server.core.face import Face, face_weights
    from server.core.fdp.facecast_json import parse_json
    from server.core.fdp.model import resolve_fdp
    from server.core.mesh import load_mesh
    from server.core.weights.params import Mode, WeightParams

    mesh = load_mesh(mesh_path)
    fdp = resolve_fdp(parse_json(fdp_text, "the draft FDP"), mesh)
    params = WeightParams(Mode.parse(mode))
    cache = None if cache_dir is None else Path(cache_dir)
    weights, cached = face_weights(
        mesh, fdp, params, cache_dir=cache, use_cache=True, progress=progress
    )
    face = Face.from_parts(mesh, fdp, mode=mode, weights=weights, weights_cached=cached)
    values = np.ascontiguousarray(face.fp_weights(label), dtype="<f4")
    return values.tobytes()
