"""The server's deformation of the demo face at MediaPipe's landmarks: the tracker's model.

The demo face is MediaPipe's canonical face, so its vertex v is Face Mesh landmark v. The server
moves vertex v by ``Σ_k W[v, k] · D_k`` (docs/ALGORITHM.md §3), D_k the displacement of feature
point k, and under a FAP semantics (:mod:`protocol.semantics`) ``D = rows · FAP values``. So the
landmarks a performer's FAPs would move, on a face of the performer's FAPU, are::

    Δ landmarks (468 × 3) = W (468 × K) · rows(semantics, FAPU) (3K × 68) · FAPs (68)

which is linear in the FAPs: the tracker picks the FAPs that best reproduce all 468 tracked
landmarks (docs/TRACKING.md §10). ``client/tracking/landmark_model.json`` holds W (the robust
weights of ``Face.demo()`` in ELL form), the demo FDP's feature points and links, the canonical
neutral positions and the stable landmarks (those that move least with expression), written by
``python -m server.core.demo.landmark_model`` from the server and kept equal to it by a test.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any

import numpy as np
from numpy.typing import NDArray

from client.errors import TrackingError
from protocol.faps import NUM_FAPS, Fapu
from protocol.feature_points import FeaturePoint
from protocol.semantics import FapSemantics, Link, fap_rows

MODEL_FILE = "landmark_model.json"
MODEL_FORMAT = "facecast-landmark-model/1"

Array = NDArray[np.float64]


@dataclass(frozen=True, slots=True, eq=False)
class LandmarkModel:
    """The demo face's deformation at its vertices (= MediaPipe landmarks).

    Attributes:
        feature_points: the K feature points, column order of ``weights``.
        fp_vertices: (K,) int64 vertex of each feature point.
        weights: (V, K) float64 eq. (5) coefficients (V = 468).
        links: follower -> (leader, per-axis factor), the demo FDP's links.
        neutral: (V, 3) float64 canonical neutral positions, cm, face axes.
        stable: landmarks that move least with expression (forehead, nose bridge, temples,
            the face oval at the temples, the cheekbone roots): the head's rigid points.
        source: what the model was computed from (face, mode, algorithm version).
    """

    feature_points: tuple[FeaturePoint, ...]
    fp_vertices: NDArray[np.int64]
    weights: Array
    links: dict[FeaturePoint, Link]
    neutral: Array
    stable: tuple[int, ...]
    source: str

    @property
    def vertex_count(self) -> int:
        return int(self.weights.shape[0])

    def rows(self, semantics: FapSemantics, fapu: dict[Fapu, float]) -> Array:
        """(3K, 68) FAP values -> feature-point displacements on a face of FAPU ``fapu``
        (FAPU0 / 1024 per unit, capture units), as the server folds them (links included)."""
        return fap_rows(semantics, self.feature_points, fapu, links=self.links)

    def basis(
        self,
        semantics: FapSemantics,
        fapu: dict[Fapu, float],
        vertices: Sequence[int] | NDArray[np.int64] | None = None,
    ) -> Array:
        """(N, 3, 68) displacement of each of ``vertices`` (default all V) per FAP unit."""
        rows = self.rows(semantics, fapu).reshape(len(self.feature_points), 3, NUM_FAPS)
        w = self.weights if vertices is None else self.weights[np.asarray(vertices)]
        return np.asarray(np.einsum("vk,kan->van", w, rows))

    def mirror(self) -> NDArray[np.int64]:
        """(V,) landmark of each landmark's mirror image (x -> -x) on the canonical face."""
        reflected = self.neutral * np.array([-1.0, 1.0, 1.0])
        d = np.linalg.norm(reflected[:, None, :] - self.neutral[None, :, :], axis=-1)
        return np.asarray(np.argmin(d, axis=1), dtype=np.int64)


def _array(obj: dict[str, Any], key: str, shape: tuple[int, ...], dtype: type) -> NDArray[Any]:
    value: NDArray[Any] = np.asarray(obj.get(key), dtype=dtype)
    if value.shape != shape:
        raise TrackingError(f"{MODEL_FILE}: {key} has shape {value.shape}, expected {shape}")
    return value


def model_from_json(obj: dict[str, Any]) -> LandmarkModel:
    """Parse the ``facecast-landmark-model/1`` object (module doc)."""
    if obj.get("format") != MODEL_FORMAT:
        raise TrackingError(f"{MODEL_FILE}: not a {MODEL_FORMAT} file")
    points = tuple(FeaturePoint.parse(p) for p in obj["feature_points"])
    v, k = int(obj["vertices"]), len(points)
    indices = np.asarray(obj["ell_indices"], dtype=np.int64)
    ell = _array(obj, "ell_weights", indices.shape, np.float64)
    if indices.ndim != 2 or indices.shape[0] != v or (indices.size and indices.max() >= k):
        raise TrackingError(f"{MODEL_FILE}: ell_indices must be ({v}, W) indices below {k}")
    weights = np.zeros((v, k))
    np.add.at(weights, (np.repeat(np.arange(v), indices.shape[1]), indices.ravel()), ell.ravel())
    links: dict[FeaturePoint, Link] = {}
    for follower, link in obj.get("links", {}).items():
        f = link["factor"]
        links[FeaturePoint.parse(follower)] = (
            FeaturePoint.parse(link["leader"]),
            (float(f[0]), float(f[1]), float(f[2])),
        )
    return LandmarkModel(
        feature_points=points,
        fp_vertices=_array(obj, "fp_vertices", (k,), np.int64),
        weights=weights,
        links=links,
        neutral=_array(obj, "neutral", (v, 3), np.float64),
        stable=tuple(int(i) for i in obj["stable"]),
        source=str(obj.get("source", "")),
    )


@cache
def landmark_model() -> LandmarkModel:
    """The shipped model (``landmark_model.json``, package data of ``client.tracking``)."""
    text = resources.files("client.tracking").joinpath(MODEL_FILE).read_text("utf-8")
    return model_from_json(json.loads(text))
