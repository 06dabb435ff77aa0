"""Stale unfinished cache writes are swept; fresh ones and finished entries are kept."""

from __future__ import annotations

import time
from pathlib import Path


def test_stale_unfinished_cache_writes_are_swept(tmp_path: Path) -> None:
    import os

    from server.core.cache import sweep_stale_temporaries

    old, fresh, entry = (
        tmp_path / n for n in ("weights-a1.tmp", "weights-b2.tmp", "weights-c.npz")
    )
    for path in (old, fresh, entry):
        path.write_bytes(b"x")
    hours_ago = time.time() - 7200
    os.utime(old, (hours_ago, hours_ago))
    os.utime(entry, (hours_ago, hours_ago))
    assert sweep_stale_temporaries(tmp_path) == 1
    assert not old.exists()
    assert fresh.exists()  # maybe another server's write in progress
    assert entry.exists()  # a finished entry is never touched
