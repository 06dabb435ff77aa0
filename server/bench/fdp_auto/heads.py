"""Heads with known feature points, for ``bench fdp-auto`` and its tests.

* ``canonical``: MediaPipe's canonical face as shipped (closed mouth and eyes); vertex i is
  landmark i, so the demo FDP's vertices are the exact answer.
* ``greta``: the old Greta head with its own ``greta_FDPs.txt`` (reference data, when
  ``FACECAST_SHARED`` names the folder holding ``realdata/``; README, "What is where").
* ``james``: a textured face scan (OBJ + mtl + JPEG) with 68 hand-placed landmarks, from the
  PyPI sdist ``menpo3d==0.8.6`` (BSD-3-Clause), fetched with pip into a cache folder, checked
  against :data:`JAMES_SHA256`, never shipped. Its landmarks are the 68-point iBUG layout
  (labelled by menpo's own groups); :data:`JAMES_MAP` names the ones MPEG-4 defines sharply.

The error of a point is its distance to the truth over the eye distance (IOD: between the eye
centres of the truth); the median is taken over :data:`server.core.fdp.auto.landmarks.PRECISE`.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import tarfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from protocol.feature_points import FeaturePoint
from server.core.mesh import Mesh
from server.errors import BenchError

JAMES_PIN = "menpo3d==0.8.6"
JAMES_ARCHIVE = "menpo3d-0.8.6.tar.gz"
JAMES_SHA256 = "96ad2c8b55b74e026cdc190cf6b1564ad7c8e6c53976cf897d6a1bf4940f084a"
JAMES_FILES = ("james.obj", "james.obj.mtl", "james.jpg", "james.ljson")
JAMES_MAP: dict[str, int] = {
    "3.12": 17, "3.8": 20, "3.11": 23, "3.7": 26, "8.4": 48, "8.3": 54, "2.5": 60, "2.4": 64,
    "8.1": 51, "8.2": 57, "2.2": 62, "2.3": 66, "9.3": 37, "9.15": 40, "2.1": 8,
    "4.6": 29, "4.4": 31, "4.2": 33, "4.1": 43, "4.3": 45, "4.5": 47,
}  # fmt: skip
"""MPEG-4 point -> index in james.ljson (menpo's groups: chin 0-16, the image-left eye 17-22,
the other eye 23-28, brows 29-33 and 43-47, nose 34-42, mouth 48-67 in iBUG order)."""


@dataclass(frozen=True)
class Head:
    """A mesh and the true (3,) position of each feature point it defines, mesh units."""

    name: str
    mesh: Mesh
    truth: dict[FeaturePoint, NDArray[np.float64]]
    iod: float


def canonical() -> Head:
    from server.core.demo.face import canonical_mesh, demo_fdp
    from server.core.fdp.model import eye_centres

    mesh = canonical_mesh()
    fdp = demo_fdp(mesh)
    truth = {fp: mesh.vertices[p.vertex].copy() for fp, p in fdp.points.items()}
    left, right, _ = eye_centres(fdp, mesh.vertices)
    return Head("canonical", mesh, truth, _distance(left, right))


def greta(shared: Path) -> Head | None:
    from server.core.fdp.model import eye_centres, load_fdp
    from server.core.mesh import load_mesh

    folder = shared / "realdata" / "meshes" / "greta_head"
    if not (folder / "greta_head.obj").is_file():
        return None
    mesh = load_mesh(folder / "greta_head.obj")
    fdp = load_fdp(folder / "greta_FDPs.txt", mesh, strict=False)
    truth = {fp: mesh.vertices[p.vertex].copy() for fp, p in fdp.points.items()}
    left, right, _ = eye_centres(fdp, mesh.vertices)
    return Head("greta", mesh, truth, _distance(left, right))


def james(cache: Path) -> Head:
    from server.core.mesh import load_mesh

    folder = fetch_james(cache)
    mesh = load_mesh(folder / "james.obj")
    doc = json.loads((folder / "james.ljson").read_text(encoding="utf-8"))
    points = np.asarray(doc["groups"]["LJSON"]["landmarks"]["points"], dtype=np.float64)
    truth = {FeaturePoint.parse(k): points[i].copy() for k, i in JAMES_MAP.items()}
    iod = _distance(points[[23, 26]].mean(axis=0), points[[17, 20]].mean(axis=0))
    return Head("james", mesh, truth, iod)


def fetch_james(cache: Path) -> Path:
    """The folder of james.* in ``cache`` (pip-downloading the pinned sdist once)."""
    folder = cache / "menpo3d-0.8.6"
    if all((folder / name).is_file() for name in JAMES_FILES):
        return folder
    cache.mkdir(parents=True, exist_ok=True)
    archive = cache / JAMES_ARCHIVE
    if not archive.is_file():
        print(f"fetching {JAMES_PIN} (3.8 MB) from PyPI with pip ...", file=sys.stderr)
        command = [sys.executable, "-m", "pip", "download", "--no-deps", "--no-binary", ":all:",
                   "--no-build-isolation", "-q", JAMES_PIN, "-d", str(cache)]  # fmt: skip
        done = subprocess.run(command, capture_output=True, text=True, timeout=300, check=False)
        if done.returncode != 0 or not archive.is_file():
            raise BenchError(f"cannot fetch {JAMES_PIN} with pip: {done.stderr.strip()[-300:]}")
    digest = hashlib.sha256(archive.read_bytes()).hexdigest()
    if digest != JAMES_SHA256:
        raise BenchError(f"{archive}: sha256 {digest} is not the pinned {JAMES_SHA256}; delete it")
    folder.mkdir(exist_ok=True)
    with tarfile.open(archive) as tar:
        for name in JAMES_FILES:
            member = tar.getmember(f"menpo3d-0.8.6/menpo3d/data/{name}")
            source = tar.extractfile(member)
            assert source is not None
            with source:
                (folder / name).write_bytes(source.read())
    return folder


def default_cache() -> Path:
    """Where fetched heads are kept: ``FACECAST_CACHE_DIR``/heads, else ``.facecast-cache``."""
    return Path(os.environ.get("FACECAST_CACHE_DIR", ".facecast-cache")) / "heads"


def errors(head: Head, points: dict[FeaturePoint, int], mesh: Mesh) -> dict[str, float]:
    """Feature point label -> error × IOD of the tagged vertex against the truth."""
    return {
        fp.label: round(float(np.linalg.norm(mesh.vertices[v] - head.truth[fp])) / head.iod, 4)
        for fp, v in sorted(points.items())
        if fp in head.truth
    }


def _distance(a: NDArray[np.float64] | None, b: NDArray[np.float64] | None) -> float:
    if a is None or b is None:
        raise BenchError("the ground truth has no eye centres to measure the eye distance")
    return float(np.linalg.norm(a - b))
