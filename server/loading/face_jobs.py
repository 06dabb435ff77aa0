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

from numpy.typing import NDArray

from server.loading.pipe import ProgressFn, pack_arrays, unpack_arrays

if TYPE_CHECKING:
    from server.core.face import Face
    from server.core.fdp.model import Fdp
    from server.core.mesh import Mesh
    from server.core.weights.tables import Weights
    from server.loading.processes import WeightsProcesses

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class FaceJob:
    """The files of a face and how to compute its weights."""

    mesh_path: Path
    fdp_path: Path
    mode: str = "robust"
    cache_dir: Path | None = None
    use_cache: bool = True
    semantics: str = "calibrated"
    """The FAP semantics the face plays (``protocol.semantics``); the weights do not depend
    on it, so it never travels to the child."""

    def args(self) -> tuple[str, str, str, str | None, bool]:
        """The job as :func:`face_job`'s arguments (msgpack types)."""
        cache = None if self.cache_dir is None else str(self.cache_dir)
        return (str(self.mesh_path), str(self.fdp_path), self.mode, cache, self.use_cache)


@dataclass(slots=True)
class PreparedFace:
    """The heavy part of loading a face: the parsed mesh and FDP, and their weights."""

    mesh: Mesh
    fdp: Fdp
    weights: Weights
    weights_cached: bool
    seconds: dict[str, float]
    """``parse`` (mesh + FDP) and ``weights`` (computed or read from the cache)."""


def prepare_face(job: FaceJob, progress: ProgressFn | None = None) -> PreparedFace:
    """Parse the face's files and compute (or read from the cache) its weights.

    Raises :class:`~server.errors.MeshError`, :class:`~server.errors.FdpError` or
    :class:`~server.errors.WeightsError` as :meth:`server.core.face.Face.load` does.
    """
    from server.core.face import face_weights
    from server.core.fdp.model import load_fdp
    from server.core.mesh import load_mesh
    from server.core.weights.params import Mode, WeightParams

    report = progress or _no_progress
    t0 = time.perf_counter()
    report("parse", 0, 2)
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
    from server.core.cache import weights_arrays

    with quiet_logger("server.core.fdp.model"):
        prepared = prepare_face(job, progress)
    mesh = prepared.mesh
    arrays: dict[str, NDArray[Any]] = {
        f"w.{name}": arr for name, arr in weights_arrays(prepared.weights).items()
    }
    arrays["mesh.vertices"] = mesh.vertices
    arrays["mesh.faces"] = mesh.faces
    if mesh.uvs is not None:
        arrays["mesh.uvs"] = mesh.uvs
    names = list(mesh.submeshes)
    for i, name in enumerate(names):
        arrays[f"mesh.submesh.{i}"] = mesh.submeshes[name]
    meta = {
        "source": mesh.source,
        "submeshes": names,
        "weights_cached": prepared.weights_cached,
        "seconds": prepared.seconds,
    }
    return pack_arrays(meta, arrays)


def decode_face_job(data: bytes) -> tuple[Mesh, Weights, bool, dict[str, float]]:
    """(mesh, weights, weights_cached, child seconds) from :func:`face_job`'s bytes."""
    from server.core.cache import weights_from_arrays
    from server.core.mesh import Mesh

    meta, arrays = unpack_arrays(data)
    mesh = Mesh(
        arrays["mesh.vertices"],
        arrays["mesh.faces"],
        arrays.get("mesh.uvs"),
        {name: arrays[f"mesh.submesh.{i}"] for i, name in enumerate(meta["submeshes"])},
        str(meta["source"]),
    )
    weights = weights_from_arrays({k[2:]: v for k, v in arrays.items() if k.startswith("w.")})
    seconds = {str(k): float(v) for k, v in meta["seconds"].items()}
    return mesh, weights, bool(meta["weights_cached"]), seconds


def load_face(
    processes: WeightsProcesses | None,
    job: FaceJob,
    *,
    face_id: str,
    progress: ProgressFn | None = None,
) -> Face:
    """The face of ``job``: :func:`face_job` in a child, then the FDP and operator here.

    Blocks the calling thread (a loading thread, never the event loop). While the job waits
    for a slot, progress reports the stage ``queued``. With ``processes`` None everything
    runs in the calling thread (:meth:`Face.load <server.core.face.Face.load>`), holding the GIL
    the server's event loop needs: its progress has the stage ``weights`` only.
    """
    from server.core.face import Face
    from server.core.fdp.model import load_fdp

    if processes is None:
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

    data = processes.run(face_job, *job.args(), progress=progress, on_queued=queued)
    t = time.perf_counter()
    mesh, weights, cached, seconds = decode_face_job(data)
    del data
    face = Face.from_parts(
        mesh,
        load_fdp(job.fdp_path, mesh),
        mode=job.mode,
        face_id=face_id,
        weights=weights,
        weights_cached=cached,
        semantics=job.semantics,
    )
    here = time.perf_counter() - t
    face.init_seconds = seconds["weights"] + here
    log.info(
        "face built id=%s parse_s=%.2f weights_s=%.2f cached=%s parent_s=%.3f",
        face_id,
        seconds["parse"],
        seconds["weights"],
        cached,
        here,
    )
    return face
