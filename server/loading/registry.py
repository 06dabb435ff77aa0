"""The faces a server offers: loaded at start-up or uploaded, with their state and progress.

A :class:`FaceRegistry` maps face ids to :class:`FaceEntry`. An uploaded face loads in a
background thread, which waits for a child process that parses the files and computes the
weights (:mod:`server.loading.processes`) and then builds the operator; ``/api/meshes/{id}``
shows ``state`` (``loading``, ``ready``, ``failed``) and the progress the child reports
(stages ``queued``, ``parse``, ``weights``). Derived HTTP payloads (geometry, compact
operator) are built once per face, off the event loop, and cached.

Upload ids come from the client-supplied file name or ``id`` field and are reduced to
``[A-Za-z0-9_.-]`` with no leading dot, so a name can never reach outside the upload folder.
"""

from __future__ import annotations

import contextlib
import hashlib
import inspect
import logging
import os
import re
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import PurePosixPath, PureWindowsPath
from typing import Any, Protocol

import msgpack
import numpy as np
from numpy.typing import NDArray

from protocol.codecs import step_for
from protocol.compact_operator import CompactOperator, RigidPivot
from protocol.faps import Fapu
from protocol.feature_points import FeaturePoint
from protocol.semantics import FapSemantics
from protocol.wire import encode
from server.errors import ServerError

log = logging.getLogger(__name__)

FDP_SUFFIXES = (".json", ".fdp", ".txt", ".xml")
MATERIAL_SUFFIXES = (".mtl", ".png", ".jpg", ".jpeg", ".bmp", ".tga", ".tif", ".tiff", ".webp")
"""Files an OBJ's material needs: the ``.mtl`` its ``mtllib`` names, the images that names."""
_MATERIAL_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9 _.+-]{0,127}")
GEOMETRY_FORMAT = "facecast-geometry/1"
_ID_CHARS = re.compile(r"[^A-Za-z0-9_.-]+")


class ServedFace(Protocol):
    """What the server reads from a face (``server.core.face.Face`` provides it)."""

    neutral: NDArray[np.float32]
    triangles: NDArray[np.int32]
    uvs: NDArray[np.float32] | None
    corner_uvs: NDArray[np.float32] | None
    texture: Any
    """A :class:`server.core.texture.Texture` (``data``, ``media_type``, ``width``,
    ``height``) or None."""
    fdp: Any
    semantics: FapSemantics

    @property
    def fapu(self) -> Mapping[Fapu, float]: ...  # read-only: a Face's dict is one

    @property
    def vertex_count(self) -> int: ...

    @property
    def bbox_diagonal(self) -> float: ...

    def deform_into(self, frame: Any, out: NDArray[np.float32]) -> object: ...

    def fp_weights(self, fp: Any) -> NDArray[np.float32]: ...

    def compact_operator(self) -> Any: ...


class UploadError(ServerError):
    """An upload is refused; ``status`` is the HTTP status to answer with."""

    def __init__(self, message: str, status: int = 400) -> None:
        super().__init__(message)
        self.status = status


FACE_ID_RULE = (
    "a face's id is its mesh file name without the extension, greta_head.obj -> greta_head; "
    "an upload's is the id it was given, else its file name's"
)
"""How face ids are formed, said wherever an unknown id is refused."""
FACES_LISTED = 8
"""Face ids an unknown-id message lists at most: 8 of 64 characters, the rule and the rest fit
the 1024 bytes of a WebSocket close reason, which the viewer's refusal is sent in."""


def safe_id(name: str) -> str:
    """A face id from a client-supplied name: base name only, stem, safe characters, ≤ 64."""
    base = PureWindowsPath(PurePosixPath(name).name).name
    stem = base.rsplit(".", 1)[0] if "." in base.lstrip(".") else base
    cleaned = _ID_CHARS.sub("_", stem).lstrip("._-")[:64]
    if not cleaned:
        raise UploadError(f"cannot make a face id from {name[:80]!r}: give an id field")
    return cleaned


def suffix_of(name: str, allowed: tuple[str, ...], what: str) -> str:
    base = PureWindowsPath(PurePosixPath(name).name).name.lower()
    for suffix in allowed:
        if base.endswith(suffix):
            return suffix
    raise UploadError(f"{what} file {base[:80]!r}: expected one of {', '.join(allowed)}")


def material_name(name: str) -> str:
    """The name an OBJ's material file is stored under: its own base name (folders dropped; the
    OBJ and the ``.mtl`` refer to it by that name), refused when it is hidden, has characters
    a file name should not, or would replace the mesh or FDP stored beside it."""
    base = PureWindowsPath(PurePosixPath(name).name).name
    suffix_of(base, MATERIAL_SUFFIXES, "material")
    if not _MATERIAL_NAME.fullmatch(base) or base.lower().startswith(("mesh.", "fdp.")):
        raise UploadError(
            f"material file {base[:80]!r}: name it with letters, digits, spaces and _.+- "
            "(not starting with 'mesh.' or 'fdp.'), and refer to it by that name"
        )
    return base


def vertex_normals(
    vertices: NDArray[np.float32], triangles: NDArray[np.int32]
) -> NDArray[np.float32]:
    """(V, 3) float32 unit normals: area-weighted sum of incident triangle normals."""
    v = vertices.astype(np.float64)
    tri = triangles.astype(np.int64)
    face_n = np.cross(v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]])
    normals = np.zeros_like(v)
    for corner in range(3):
        np.add.at(normals, tri[:, corner], face_n)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    np.divide(normals, length, out=normals, where=length > 0)
    return normals.astype(np.float32)


@dataclass(eq=False)
class FaceEntry:
    """One face id and what is known about it."""

    id: str
    origin: str
    """"demo", "config" or "upload"."""
    state: str = "loading"
    stage: str = ""
    done: int = 0
    total: int = 0
    error: str | None = None
    face: ServedFace | None = None
    hide: str | None = None
    """A folder whose path is cut from error messages (an upload's folder: the API is
    readable by every viewer, and this machine's paths are not theirs to see)."""

    def shown(self, message: str) -> str:
        """``message`` without :attr:`hide`: files in it by their own names, the folder itself
        (say, in a glTF resolver's "escapes resolver root ...") as ``<upload folder>``."""
        if not self.hide:
            return message
        folder = self.hide.rstrip("/\\")
        return message.replace(folder + os.sep, "").replace(folder, "<upload folder>")

    started: float = field(default_factory=time.time)
    finished: float | None = None
    revision: int = 0
    """How many times the face's FDP was replaced (``PUT /api/meshes/{id}/fdp``)."""
    update: dict[str, Any] | None = None
    """The FDP replacement under way or last done: ``state`` (``loading``, ``ready``,
    ``failed``), ``revision`` (the one it makes), ``stage``, ``done``, ``total``, ``error``."""
    _cache: dict[str, tuple[bytes, str]] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def progress(self, stage: str, done: int, total: int) -> None:
        """Progress callback of the loading (called from its thread, relayed from the child)."""
        self.stage, self.done, self.total = stage, done, total

    @property
    def fraction(self) -> float:
        if self.state == "ready":
            return 1.0
        return self.done / self.total if self.total else 0.0

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "id": self.id,
            "origin": self.origin,
            "state": self.state,
            "weights": {
                "stage": self.stage,
                "done": self.done,
                "total": self.total,
                "progress": round(self.fraction, 4),
            },
        }
        if self.error is not None:
            out["error"] = self.error
        face = self.face
        if face is not None:
            out["vertex_count"] = face.vertex_count
            out["face_count"] = int(face.triangles.shape[0])
        out["fdp_revision"] = self.revision
        if self.update is not None:
            out["fdp_update"] = dict(self.update)
        return out

    def details(self) -> dict[str, Any]:
        out = self.summary()
        face = self.face
        if face is None:
            return out
        points = []
        confidence = _fdp_confidence(face)
        for fp, point in sorted(_fdp_points(face).items()):
            item = {"label": fp.label, "vertex": int(point), "description": fp.description}
            item["confidence"] = confidence.get(fp)
            points.append(item)
        out["feature_points"] = points
        out["fapu"] = {unit.value: float(value) for unit, value in face.fapu.items()}
        out["bbox_diagonal"] = float(face.bbox_diagonal)
        out["step"] = step_for(face.bbox_diagonal)
        out["has_uvs"] = face.uvs is not None
        out["texture"] = texture_info(face)
        return out

    def replace_face(self, face: ServedFace) -> None:
        """Serve ``face`` (the same mesh, a new FDP) from now on: sessions deform with it from
        their next frame, and the payloads built for the old one are dropped."""
        with self._lock:
            self.face = face
            self._cache.clear()
            self.revision += 1

    def cached(self, name: str, build: Callable[[ServedFace], bytes]) -> tuple[bytes, str]:
        """``build(face)`` once (blocking; call from a thread) with its strong ETag."""
        with self._lock:
            hit = self._cache.get(name)
            if hit is None:
                if self.face is None:
                    raise UploadError(f"face {self.id!r} is not ready", 409)
                data = build(self.face)
                etag = '"' + hashlib.sha256(data).hexdigest()[:32] + '"'
                hit = self._cache[name] = (data, etag)
            return hit


def _fdp_confidence(face: ServedFace) -> dict[FeaturePoint, float | None]:
    """Feature point -> how sure ``fdp auto`` was of it (None: placed by hand)."""
    points = getattr(face.fdp, "points", {})
    return {fp: getattr(p, "confidence", None) for fp, p in points.items()}


def _fdp_points(face: ServedFace) -> dict[FeaturePoint, int]:
    points = getattr(face.fdp, "points", {})
    return {fp: int(getattr(p, "vertex", p)) for fp, p in points.items()}


def texture_info(face: ServedFace) -> dict[str, Any] | None:
    """What the geometry payload says of the face's texture (None: it has none)."""
    texture = face.texture
    if texture is None:
        return None
    return {
        "media_type": texture.media_type,
        "width": int(texture.width),
        "height": int(texture.height),
        "bytes": len(texture.data),
    }


def texture_bytes(face: ServedFace) -> bytes:
    """The ``/texture`` payload: the encoded image as the mesh's file had it (PNG or JPEG)."""
    if face.texture is None:
        raise UploadError("this face has no texture", 404)
    data: bytes = face.texture.data
    return data


def geometry_bytes(face: ServedFace) -> bytes:
    """The ``/geometry`` payload: one msgpack map, arrays as little-endian binary.

    Keys: ``format``, ``vertex_count``, ``face_count``, ``positions`` (V×3 f32, neutral, mesh
    units), ``indices`` (F×3 u32), ``normals`` (V×3 f32), ``uvs`` (V×2 f32 or nil),
    ``corner_uvs`` (F×3×2 f32, the UVs of each triangle corner in ``indices`` order, or nil),
    ``texture`` (nil, or ``media_type``/``width``/``height``/``bytes`` of the image served at
    ``/api/meshes/{id}/texture``), ``feature_points`` ({label: vertex}), ``bbox_diagonal``,
    ``step`` (the q16 step). PROTOCOL.md §3.4.1.
    """
    neutral = np.ascontiguousarray(face.neutral, dtype="<f4")
    tris = np.ascontiguousarray(face.triangles, dtype="<u4")
    uvs = None if face.uvs is None else np.ascontiguousarray(face.uvs, dtype="<f4").tobytes()
    corners = face.corner_uvs
    doc = {
        "format": GEOMETRY_FORMAT,
        "vertex_count": int(neutral.shape[0]),
        "face_count": int(tris.shape[0]),
        "positions": neutral.tobytes(),
        "indices": tris.tobytes(),
        "normals": vertex_normals(face.neutral, face.triangles).astype("<f4").tobytes(),
        "uvs": uvs,
        "corner_uvs": None
        if corners is None
        else np.ascontiguousarray(corners, dtype="<f4").tobytes(),
        "texture": texture_info(face),
        "feature_points": {fp.label: v for fp, v in sorted(_fdp_points(face).items())},
        "bbox_diagonal": float(face.bbox_diagonal),
        "step": step_for(face.bbox_diagonal),
    }
    data: bytes = msgpack.packb(doc, use_bin_type=True)
    return data


def operator_bytes(face: ServedFace) -> bytes:
    """The encoded ``operator`` message of a compact viewer (built once per face)."""
    op = face.compact_operator()
    fap_matrix = op["fap_matrix"]
    parts: list[Any] = getattr(face, "rigid_parts", list)()
    rigid = tuple(RigidPivot(*part) for part in parts)
    # The profiles and clamp flags let the viewer fold FAP 1/2 in itself: the server relays
    # frames unfolded (server.hub.render.compact_relay).
    message = CompactOperator(
        face.vertex_count,
        int(fap_matrix.shape[0]) // 3,
        op["indices"],
        op["weights"],
        fap_matrix,
        rigid,
        unidirectional=op.get("unidirectional"),
        viseme_profiles=op.get("viseme_profiles"),
        expression_profiles=op.get("expression_profiles"),
    )
    return encode(message)


Loader = Callable[[Callable[[str, int, int], None]], ServedFace]


def call_with_progress(
    fn: Callable[..., Any], progress: Callable[[str, int, int], None], *args: Any, **kwargs: Any
) -> Any:
    """Call ``fn``, passing ``progress=`` only if it accepts one."""
    try:
        accepts = "progress" in inspect.signature(fn).parameters
    except (TypeError, ValueError):
        accepts = False
    if accepts:
        kwargs["progress"] = progress
    return fn(*args, **kwargs)


def warm_up(face: ServedFace) -> None:
    """Deform a few frames once so compiled kernels (numba) are built before serving.

    The first call of a JIT kernel takes seconds; on the event loop it would stall every
    connection, so it happens here, in the loading thread.
    """
    from protocol.frame import FapFrame, Viseme

    out = np.zeros((face.vertex_count, 3), dtype=np.float32)
    for frame in (
        FapFrame(),
        FapFrame.from_mapping(
            {3: 200.0, 19: 500.0, 23: 1000.0, 48: 1000.0, 49: 2000.0}, viseme=Viseme(10, 1, 40)
        ),
    ):
        face.deform_into(frame, out)


class FaceRegistry:
    """Face ids → entries. Reads are lock-free; loading runs in worker threads (an upload's
    heavy part in a child process, see :mod:`server.loading.processes`)."""

    def __init__(self) -> None:
        self._entries: dict[str, FaceEntry] = {}
        self._order: list[str] = []

    def __iter__(self) -> Iterator[FaceEntry]:
        return (self._entries[i] for i in self._order)

    def __len__(self) -> int:
        return len(self._entries)

    def get(self, face_id: str) -> FaceEntry | None:
        return self._entries.get(face_id)

    def ready_face(self, face_id: str) -> ServedFace | None:
        entry = self._entries.get(face_id)
        return entry.face if entry is not None and entry.state == "ready" else None

    def face_failed(self, face_id: str, error: str) -> None:
        """A ready face failed while serving: it is ``failed`` from now on, with ``error``
        (shown without the upload folder), and no viewer is sent to it any more."""
        entry = self._entries.get(face_id)
        if entry is None or entry.state != "ready":
            return
        error = entry.shown(error)
        entry.state, entry.error = "failed", f"failed while serving: {error}"[:500]
        log.error("face failed while serving id=%s error=%s", face_id, error)

    def failure(self, face_id: str) -> str | None:
        entry = self._entries.get(face_id)
        return entry.error if entry is not None and entry.state == "failed" else None

    def ready_ids(self) -> list[str]:
        return [i for i in self._order if self._entries[i].state == "ready"]

    @property
    def default_id(self) -> str | None:
        ready = self.ready_ids()
        return ready[0] if ready else None

    def unknown(self, face_id: str, where: str = "on this server") -> str:
        """What to tell a client that asked for ``face_id``, which does not exist: the ids that
        do, and how an id is formed (a name with its file extension gets the likely id)."""
        ids = [i for i in self._order if self._entries[i].state != "failed"]
        shown = ", ".join(ids[:FACES_LISTED]) + (
            f" and {len(ids) - FACES_LISTED} more" if len(ids) > FACES_LISTED else ""
        )
        said = f"no mesh {face_id!r} {where}; " + (
            f"its faces: {shown}" if ids else "it has no faces (serve --mesh M --fdp F)"
        )
        try:
            stem = safe_id(face_id)
        except UploadError:  # nothing id-like in it
            stem = face_id
        if stem != face_id and stem in self._entries:
            said += f"; did you mean {stem!r}?"
        return f"{said} ({FACE_ID_RULE})"

    def reserve(self, face_id: str, origin: str) -> FaceEntry:
        if face_id in self._entries:
            raise UploadError(f"a face with id {face_id!r} already exists", 409)
        entry = FaceEntry(face_id, origin)
        self._entries[face_id] = entry
        self._order.append(face_id)
        return entry

    def forget(self, face_id: str) -> None:
        if self._entries.pop(face_id, None) is not None:
            self._order.remove(face_id)

    def load_now(self, entry: FaceEntry, loader: Loader) -> None:
        """Run ``loader`` in this thread, recording the outcome in ``entry``."""
        t0 = time.perf_counter()
        try:
            face = loader(entry.progress)
            warm_up(face)  # it can fail too (memory, a compile): then the face failed
        except Exception as exc:
            message = str(exc) or type(exc).__name__
            message = entry.shown(message)
            entry.state, entry.error = "failed", message
            entry.finished = time.time()
            log.error("face failed id=%s error=%s", entry.id, exc)
            raise
        entry.face = face
        entry.state = "ready"
        entry.finished = time.time()
        log.info(
            "face ready id=%s vertices=%d seconds=%.2f",
            entry.id,
            face.vertex_count,
            time.perf_counter() - t0,
        )

    def reload_in_background(self, entry: FaceEntry, loader: Loader) -> threading.Thread:
        """Build a ready face's replacement with ``loader`` in a thread; the old face is served
        until it is ready (:meth:`FaceEntry.replace_face`). Its progress and outcome are
        ``entry.update``."""
        update: dict[str, Any] = {"state": "loading", "revision": entry.revision + 1}
        update.update(stage="queued", done=0, total=0, error=None)
        entry.update = update

        def progress(stage: str, done: int, total: int) -> None:
            update.update(stage=stage, done=done, total=total)

        def run() -> None:
            try:
                face = loader(progress)
                warm_up(face)
            except Exception as exc:
                message = str(exc) or type(exc).__name__
                update["error"] = message.replace(entry.hide, "") if entry.hide else message
                update["state"] = "failed"
                log.error("face update failed id=%s error=%s", entry.id, exc)
                return
            entry.replace_face(face)
            update["state"] = "ready"
            log.info("face updated id=%s revision=%d", entry.id, entry.revision)

        thread = threading.Thread(target=run, name=f"face-update-{entry.id}", daemon=True)
        thread.start()
        return thread

    def load_in_background(self, entry: FaceEntry, loader: Loader) -> threading.Thread:
        def run() -> None:
            # A failure is recorded in the entry and logged by load_now.
            with contextlib.suppress(Exception):
                self.load_now(entry, loader)

        thread = threading.Thread(target=run, name=f"face-{entry.id}", daemon=True)
        thread.start()
        return thread
