"""Soak: many viewers for a long time — no memory growth, no fps decay.

Long form (FACECAST_SLOW=1): 500 viewers (5 probe processes x 100, one 30 fps source each) for
10 minutes: server RSS growth <= 20 MB after the warm-up, every viewer >= 29.5 fps, and the
delivered fraction in the last third of the run no lower than in the first third.
CI form: 50 viewers for 10 s, the same assertions with the memory bound scaled to the viewer
count (20 MB x 50/500 = 2 MB, floored at 5 MB for allocator noise).
"""

from __future__ import annotations

import asyncio
import os
import statistics
import time
from typing import Any

import pytest

from tests.support.faults import MIN_FPS, Probe, Spawn, alive, assert_fps, long_form, rss_mb
from tests.support.live_server import ServerProcess


async def soak(
    server: ServerProcess, *, probes: int, viewers: int, seconds: float, warmup: float
) -> dict[str, Any]:
    running = [
        Probe(server, f"soak{i}", viewers=viewers, seconds=seconds, warmup=warmup).start(120)
        for i in range(probes)
    ]
    samples: list[tuple[float, float]] = []
    try:
        start = time.monotonic()
        await asyncio.sleep(warmup)
        while time.monotonic() - start < seconds - 0.5:
            samples.append((time.monotonic() - start, rss_mb(server)))
            await asyncio.sleep(min(5.0, max(0.5, seconds / 20)))
        results = [await asyncio.to_thread(p.result) for p in running]
    finally:
        for p in running:
            p.kill()
    return {"results": results, "samples": samples}


def check(out: dict[str, Any], *, memory_mb: float) -> None:
    results, samples = out["results"], out["samples"]
    growth = samples[-1][1] - samples[0][1]
    series = [x for r in results for x in r["series"]]
    thirds = max(1, len(results[0]["series"]) // 3)
    first = statistics.fmean(x for r in results for x in r["series"][:thirds])
    last = statistics.fmean(x for r in results for x in r["series"][-thirds:])
    low = min(r["min_fps"] for r in results)
    print(
        f"\nsoak: {sum(len(r['viewers']) for r in results)} viewers, min fps {low}, "
        f"delivered first third {first:.4f} last third {last:.4f}, RSS "
        f"{samples[0][1]:.1f} -> {samples[-1][1]:.1f} MB (max "
        f"{max(s[1] for s in samples):.1f}), {len(series)} per-second points"
    )
    for result in results:
        assert_fps(result, MIN_FPS)
    assert last >= first - 0.005, f"fps decays: delivered {first:.4f} -> {last:.4f}"
    assert growth <= memory_mb, f"server RSS grew {growth:.1f} MB during the soak"


@pytest.mark.timeout(120)
async def test_soak_ci_form(spawn: Spawn) -> None:
    """50 viewers, 10 s, on a fresh server (its memory figure is its own)."""
    server = spawn()
    out = await soak(server, probes=1, viewers=50, seconds=10.0, warmup=2.0)
    assert alive(server)
    check(out, memory_mb=5.0)


@long_form
@pytest.mark.slow
@pytest.mark.timeout(1200)
async def test_soak_long_form(spawn: Spawn) -> None:
    """500 viewers for 10 minutes (from one address: lift the per-host connection limit).

    ``FACECAST_SOAK_VIEWERS`` / ``FACECAST_SOAK_SECONDS`` run a medium form (the memory bound
    scales with the viewer count, as in the CI form).
    """
    viewers = int(os.environ.get("FACECAST_SOAK_VIEWERS", "500"))
    seconds = float(os.environ.get("FACECAST_SOAK_SECONDS", "600"))
    probes = max(1, (viewers + 99) // 100)
    server = spawn(env={"FACECAST_MAX_CONNECTIONS_PER_HOST": "0"})
    out = await soak(server, probes=probes, viewers=viewers // probes, seconds=seconds, warmup=30.0)
    assert alive(server)
    check(out, memory_mb=max(5.0, 20.0 * viewers / 500))
