"""Loading an uploaded face: the job a weights child runs (:func:`face_job`: parse the mesh and
the FDP, compute or read the weights) and the parent's half (:func:`load_face`: parse the small
FDP again, since an ``Fdp`` has no encoding but pickle, and build the operator: tens of
milliseconds for 100k vertices).

Without child processes (``weights_processes = 0``) :func:`load_face` does all of it in the
calling thread, as :meth:`server.core.face.Face.load` does.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from server.loading.pipe import ProgressFn, pack_arrays, unpack_arrays

if TYPE_CHECKING:
    from server.core.face import Face
    from server.core.fdp.model import Fdp
    from server.core.mesh import Mesh
    from server.core.weights.tables import Weights
    from server.loading.processes import WeightsProcesses

log = logging.getLogger(__name__)

FACE_DETECTOR = "client.tracking.facemesh:image_face_mesh"
"""What tags an uploaded face without an FDP (MediaPipe Face Mesh, the ``vision`` extra), as
``"module:qualname"`` of a function returning a context manager with a ``landmarks(rgb)``
method. The job imports it by name, in the child: the server process never loads MediaPipe,
and a server without the extra says so on the upload (the import error names the install)."""


@dataclass(frozen=True, slots=True)
class FaceJob:
    """The files of a face and how to compute its weights.

    ``fdp_path`` None: the face has no FDP yet; :func:`auto_face_job` tags it (``fdp auto``)
    and writes the FDP, and the mesh copy it may need, into ``mesh_path``'s folder.
    """

    mesh_path: Path
    fdp_path: Path | None
    mode: str = "robust"
    cache_dir: Path | None = None
    use_cache: bool = True
    semantics: str = "calibrated"
    """The FAP semantics the face plays (``protocol.semantics``); the weights do not depend
    on it, so it never travels to the child."""

    def args(self) -> tuple[str, str, str, str | None, bool]:
        """The job as :func:`face_job`'s arguments (msgpack types)."""
        if self.fdp_path is None:
            raise ValueError("a face without an FDP is auto_face_job's: use auto_args")
        cache = None if self.cache_dir is None else str(self.cache_dir)
        return (str(self.mesh_path), str(self.fdp_path), self.mode, cache, self.use_cache)

    def auto_args(self, detector: str) -> tuple[str, str, str | None, bool, str]:
        """The job as :func:`auto_face_job`'s arguments (msgpack types)."""
        cache = None if self.cache_dir is None else str(self.cache_dir)
        return (str(self.mesh_path), self.mode, cache, self.use_cache, detector)


@dataclass(slots=True)
class PreparedFace:
    """The heavy part of loading a face: the parsed mesh and FDP, and their weights."""

    mesh: Mesh
    fdp: Fdp
    weights: Weights
    weights_cached: bool
    seconds: dict[str, float]
    """``parse`` (mesh + FDP) and ``weights`` (computed or read from the cache)."""


def prepare_face(
    job: FaceJob, progress: ProgressFn | None = None, mesh: Mesh | None = None
) -> PreparedFace:
    """Parse the face's files (the mesh unless ``mesh`` is given: it was parsed already) and
    compute (or read from the cache) its weights.

    Raises :class:`~server.errors.MeshError`, :class:`~server.errors.FdpError` or
    :class:`~server.errors.WeightsError` as :meth:`server.core.face.Face.load` does.
    """
    from server.core.face import face_weights
    from server.core.fdp.model import load_fdp
    from server.core.mesh import load_mesh
    from server.core.weights.params import Mode, WeightParams

    report = progress or _no_progress
    t0 = time.perf_counter()
    if job.fdp_path is None:
        raise ValueError("prepare_face needs the face's FDP")
    report("parse", 0, 2)
    if mesh is None:
        mesh = load_mesh(job.mesh_path)
    report("parse", 1, 2)
    fdp = load_fdp(job.fdp_path, mesh)
    report("parse", 2, 2)
    t1 = time.perf_counter()
    weights, cached = face_weights(
        mesh,
        fdp,
        WeightParams(Mode.parse(job.mode)),
        cache_dir=job.cache_dir,
        use_cache=job.use_cache,
        progress=progress,
    )
    seconds = {"parse": t1 - t0, "weights": time.perf_counter() - t1}
    return PreparedFace(mesh, fdp, weights, cached, seconds)


def _no_progress(stage: str, done: int, total: int) -> None:
    pass


@contextlib.contextmanager
def quiet_logger(name: str, level: int = logging.ERROR) -> Iterator[None]:
    """Records of logger ``name`` below ``level`` dropped for a while (this process only)."""
    logger = logging.getLogger(name)
    before = logger.level
    logger.setLevel(level)
    try:
        yield
    finally:
        logger.setLevel(before)


_TINY_OBJ = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n"


def warm_face_job() -> None:
    """A standby child's warm-up for :func:`face_job`: the imports, trimesh's OBJ reader, and
    the weights of the demo face, so numba's compiled functions are loaded and scipy's
    graph code has run once. ~0.8 s of one core, while no upload is waiting."""
    import io

    import trimesh

    from server.core import cache  # noqa: F401 (face_job encodes with it)
    from server.core.demo.face import demo_fdp, demo_mesh
    from server.core.face import face_weights
    from server.core.weights.params import Mode, WeightParams

    trimesh.load(io.BytesIO(_TINY_OBJ), file_type="obj", process=False, maintain_order=True)
    mesh = demo_mesh()
    face_weights(mesh, demo_fdp(mesh), WeightParams(Mode.ROBUST), cache_dir=None, use_cache=False)


def face_job(
    mesh_path: str,
    fdp_path: str,
    mode: str,
    cache_dir: str | None,
    use_cache: bool,
    progress: ProgressFn | None = None,
) -> bytes:
    """:func:`prepare_face` of a :class:`FaceJob`, encoded: mesh and weights arrays. Runs in
    the child. The FDP's notes are not logged here: the parent parses the FDP again and logs
    them.
    """
    job = FaceJob(
        Path(mesh_path),
        Path(fdp_path),
        mode,
        None if cache_dir is None else Path(cache_dir),
        use_cache,
    )
    with quiet_logger("server.core.fdp.model"):
        prepared = prepare_face(job, progress)
    return encode_prepared(prepared, Path(fdp_path))


def auto_face_job(
    mesh_path: str,
    mode: str,
    cache_dir: str | None,
    use_cache: bool,
    detector: str,
    progress: ProgressFn | None = None,
) -> bytes:
    """A face without an FDP: tag it (:func:`server.loading.fdp_jobs.tag_upload`, progress
    stages ``orient``, ``views``, ``place``), then :func:`face_job`'s work on the mesh in
    memory. The payload names the FDP written (and the mesh copy, as the mesh's source)."""
    from server.loading.fdp_jobs import tag_upload

    tagged = tag_upload(Path(mesh_path), detector, progress)
    cache = None if cache_dir is None else Path(cache_dir)
    job = FaceJob(tagged.mesh_path, tagged.fdp_path, mode, cache, use_cache)
    with quiet_logger("server.core.fdp.model"):
        prepared = prepare_face(job, progress, mesh=tagged.mesh)
    return encode_prepared(prepared, tagged.fdp_path, tagged.notes)


def encode_prepared(
    prepared: PreparedFace, fdp_path: Path, notes: list[str] | None = None
) -> bytes:
    """A :class:`PreparedFace` as the child's answer: mesh and weights arrays, and metadata."""
    from server.core.cache import weights_arrays

    arrays: dict[str, NDArray[Any]] = {
        f"w.{name}": arr for name, arr in weights_arrays(prepared.weights).items()
    }
    meta = mesh_payload(prepared.mesh, arrays)
    meta["weights_cached"] = prepared.weights_cached
    meta["seconds"] = prepared.seconds
    meta["fdp_path"] = str(fdp_path)
    meta["notes"] = list(notes or [])
    return pack_arrays(meta, arrays)


def mesh_payload(mesh: Mesh, arrays: dict[str, NDArray[Any]]) -> dict[str, Any]:
    """Put ``mesh``'s arrays into ``arrays`` (``mesh.*``: vertices, faces, UVs, corner UVs, the
    encoded texture as uint8, each submesh) and return the metadata that rebuilds it."""
    arrays["mesh.vertices"] = mesh.vertices
    arrays["mesh.faces"] = mesh.faces
    if mesh.uvs is not None:
        arrays["mesh.uvs"] = mesh.uvs
    if mesh.corner_uvs is not None:
        arrays["mesh.corner_uvs"] = mesh.corner_uvs
    texture = None
    if mesh.texture is not None:
        arrays["mesh.texture"] = np.frombuffer(mesh.texture.data, dtype=np.uint8)
        texture = [mesh.texture.media_type, mesh.texture.width, mesh.texture.height]
    names = list(mesh.submeshes)
    for i, name in enumerate(names):
        arrays[f"mesh.submesh.{i}"] = mesh.submeshes[name]
    return {"source": mesh.source, "submeshes": names, "texture": texture}


def mesh_from_payload(meta: dict[str, Any], arrays: dict[str, NDArray[Any]]) -> Mesh:
    """The :class:`~server.core.mesh.Mesh` :func:`mesh_payload` packed (texture included)."""
    from server.core.mesh import Mesh
    from server.core.texture import Texture

    texture = None
    if meta.get("texture") is not None:
        media_type, width, height = meta["texture"]
        data = arrays["mesh.texture"].tobytes()
        texture = Texture(data, str(media_type), int(width), int(height))
    return Mesh(
        arrays["mesh.vertices"],
        arrays["mesh.faces"],
        arrays.get("mesh.uvs"),
        {name: arrays[f"mesh.submesh.{i}"] for i, name in enumerate(meta["submeshes"])},
        str(meta["source"]),
        corner_uvs=arrays.get("mesh.corner_uvs"),
        texture=texture,
    )


@dataclass(slots=True)
class ChildFace:
    """A face as a child prepared it (:func:`encode_prepared`)."""

    mesh: Mesh
    weights: Weights
    weights_cached: bool
    seconds: dict[str, float]
    fdp_path: Path
    notes: list[str]


def decode_child_face(data: bytes) -> ChildFace:
    """:func:`face_job`'s or :func:`auto_face_job`'s bytes, decoded."""
    from server.core.cache import weights_from_arrays

    meta, arrays = unpack_arrays(data)
    mesh = mesh_from_payload(meta, arrays)
    weights = weights_from_arrays({k[2:]: v for k, v in arrays.items() if k.startswith("w.")})
    seconds = {str(k): float(v) for k, v in meta["seconds"].items()}
    notes = [str(n) for n in meta.get("notes", [])]
    cached = bool(meta["weights_cached"])
    return ChildFace(mesh, weights, cached, seconds, Path(meta["fdp_path"]), notes)


def decode_face_job(data: bytes) -> tuple[Mesh, Weights, bool, dict[str, float]]:
    """(mesh, weights, weights_cached, child seconds) from :func:`face_job`'s bytes."""
    child = decode_child_face(data)
    return child.mesh, child.weights, child.weights_cached, child.seconds


def load_face(
    processes: WeightsProcesses | None,
    job: FaceJob,
    *,
    face_id: str,
    progress: ProgressFn | None = None,
    detector: str = FACE_DETECTOR,
) -> Face:
    """The face of ``job``: :func:`face_job` (or, without an FDP, :func:`auto_face_job` with
    ``detector``) in a child, then the FDP and operator here.

    Blocks the calling thread (a loading thread, never the event loop). While the job waits
    for a slot, progress reports the stage ``queued``. With ``processes`` None everything
    runs in the calling thread (:meth:`Face.load <server.core.face.Face.load>`), holding the GIL
    the server's event loop needs: its progress has the stage ``weights`` only (and the
    tagging stages for a face without an FDP).
    """
    from server.core.face import Face

    if processes is None and job.fdp_path is not None:
        t = time.perf_counter()
        face = Face.load(
            job.mesh_path,
            job.fdp_path,
            job.mode,
            job.cache_dir,
            use_cache=job.use_cache,
            face_id=face_id,
            progress=progress,
            semantics=job.semantics,
        )
        log.info(
            "face built in-thread id=%s seconds=%.2f cached=%s",
            face_id,
            time.perf_counter() - t,
            face.weights_cached,
        )
        return face

    def queued() -> None:
        if progress is not None:
            progress("queued", 0, 0)

    if processes is None:
        data = auto_face_job(*job.auto_args(detector), progress=progress)
    elif job.fdp_path is None:
        args = job.auto_args(detector)
        data = processes.run(auto_face_job, *args, progress=progress, on_queued=queued)
    else:
        data = processes.run(face_job, *job.args(), progress=progress, on_queued=queued)
    return _face_of(decode_child_face(data), job.mode, face_id, job.semantics)


def _face_of(child: ChildFace, mode: str, face_id: str, semantics: str) -> Face:
    """The parent's half: the FDP parsed again for the mesh, and the operator built."""
    from server.core.face import Face
    from server.core.fdp.model import load_fdp

    t = time.perf_counter()
    face = Face.from_parts(
        child.mesh,
        load_fdp(child.fdp_path, child.mesh),
        mode=mode,
        face_id=face_id,
        weights=child.weights,
        weights_cached=child.weights_cached,
        semantics=semantics,
    )
    here = time.perf_counter() - t
    face.init_seconds = child.seconds["weights"] + here
    for note in child.notes:
        log.info("face %s: %s", face_id, note)
    log.info(
        "face built id=%s parse_s=%.2f weights_s=%.2f cached=%s parent_s=%.3f",
        face_id,
        child.seconds["parse"],
        child.seconds["weights"],
        child.weights_cached,
        here,
    )
    return face


def rebuild_face(
    processes: WeightsProcesses | None,
    mesh: Mesh,
    fdp_path: Path,
    *,
    mode: str,
    cache_dir: Path | None,
    face_id: str,
    semantics: str = "calibrated",
    progress: ProgressFn | None = None,
) -> Face:
    """A served face built again with the FDP at ``fdp_path``: ``mesh`` is the one it has
    (parsed already, texture and all), so the child only computes the weights
    (:func:`server.loading.fdp_jobs.weights_job`; a previewed draft's come from the cache),
    and the operator is built here. Blocks the calling thread."""
    from server.core.cache import weights_from_arrays
    from server.core.face import Face
    from server.core.fdp.model import load_fdp
    from server.loading.fdp_jobs import mesh_args, weights_job

    text = fdp_path.read_text(encoding="utf-8")
    cache = None if cache_dir is None else str(cache_dir)
    args = (*mesh_args(mesh), text, mode, cache, None)
    if processes is None:
        data = weights_job(*args, progress=progress)
    else:

        def queued() -> None:
            if progress is not None:
                progress("queued", 0, 0)

        data = processes.run(weights_job, *args, progress=progress, on_queued=queued)
    meta, arrays = unpack_arrays(data)
    return Face.from_parts(
        mesh,
        load_fdp(fdp_path, mesh),
        mode=mode,
        face_id=face_id,
        weights=weights_from_arrays(arrays),
        weights_cached=bool(meta["weights_cached"]),
        semantics=semantics,
    )
