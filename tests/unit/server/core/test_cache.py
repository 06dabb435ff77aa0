"""A damaged weights-cache entry is recomputed and rewritten, whatever the damage.

An empty entry (what a power loss can leave behind a rename that was not synced) used to
raise ``EOFError`` through the loader, so that face failed to load on every retry.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from server.core.demo.face import demo_fdp, demo_mesh
from server.core.face import face_weights
from server.core.weights.params import Mode, WeightParams
from server.core.weights.tables import Weights

Damage = Callable[[Path], None]


def _empty(path: Path) -> None:
    path.write_bytes(b"")


def _truncated(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 3])


def _random(path: Path) -> None:
    path.write_bytes(np.random.default_rng(0).bytes(4096))


def _objects(path: Path) -> None:
    with path.open("wb") as fh:  # an array of Python objects: loading it needs pickle
        np.save(fh, np.array([{"key": "x"}], dtype=object), allow_pickle=True)


def _flipped(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("damage", [_empty, _truncated, _random, _objects, _flipped])
def test_a_damaged_entry_is_recomputed_and_rewritten(
    tmp_path: Path, damage: Damage, caplog: pytest.LogCaptureFixture
) -> None:
    mesh = demo_mesh()
    fdp = demo_fdp(mesh)
    params = WeightParams(Mode.ROBUST)

    def load() -> tuple[Weights, bool]:
        return face_weights(mesh, fdp, params, cache_dir=tmp_path, use_cache=True)

    first, hit = load()
    assert not hit
    (path,) = tmp_path.rglob("*.npz")
    damage(path)
    again, hit = load()
    assert not hit  # recomputed, not trusted
    assert "recomputing" in caplog.text
    d = np.random.default_rng(1).normal(size=(len(fdp.points), 3))
    np.testing.assert_array_equal(again.apply(d), first.apply(d))
    _, hit = load()
    assert hit  # and the entry was rewritten whole
