"""The demo animation: what it contains, that it is deterministic, and the live demo session."""

from __future__ import annotations

import time

import numpy as np

from protocol.faps import fap
from protocol.messages import Codec, DeltaFrame
from server.hub.demo_source import FAPS_USED, PERIOD, DemoAnimation
from tests.support.live_server import (
    ServerProcess,
    collect_deltas,
    recv_until,
    send_frames,
    source,
    viewer,
)

FPS = 30.0


def _loop() -> list[dict[int, float]]:
    anim = DemoAnimation(FPS)
    return [anim.frame(n).as_mapping() for n in range(int(PERIOD * FPS))]


def test_demo_is_deterministic_and_loops() -> None:
    a, b = DemoAnimation(FPS), DemoAnimation(FPS)
    for n in (0, 17, 200, 359):
        assert a.frame(n) == b.frame(n)
    one = a.frame_at(3.7)
    later = a.frame_at(3.7 + PERIOD)
    np.testing.assert_allclose(one.values, later.values, atol=1e-3)
    assert one.viseme == later.viseme
    frame = a.frame(45)
    assert frame.number == 45
    assert frame.timestamp == 1.5


def test_demo_values_stay_in_the_mpeg4_ranges_and_every_frame_is_complete() -> None:
    for mapping in _loop():
        assert set(mapping) == set(FAPS_USED)
        for number, value in mapping.items():
            lo, hi = fap(number).value_range
            assert lo <= value <= hi, (number, value)


def test_demo_contains_blinks_brows_smile_speech_and_a_head_turn() -> None:
    frames = _loop()
    series = {n: np.array([f[n] for f in frames]) for n in (3, 12, 19, 31, 49)}
    closed = series[19] > 0.9 * 1024
    blinks = int(np.count_nonzero(closed[1:] & ~closed[:-1]))
    assert blinks >= 5  # including the double blink
    assert series[31].max() > 200  # brows up
    assert series[31].min() < -100  # and knitted in the frown
    assert series[12].max() > 200  # smile
    jaw = series[3]
    assert jaw.max() > 400
    assert int(np.count_nonzero((jaw[1:] > 150) & (jaw[:-1] <= 150))) >= 6  # syllables
    assert series[49].max() * 1e-5 > 0.25  # head turn, radians
    anim = DemoAnimation(FPS)
    visemes = {anim.frame(n).viseme.select1 for n in range(int(PERIOD * FPS))}  # type: ignore[union-attr]
    assert len(visemes) >= 8


async def test_the_demo_session_streams_at_30_fps(dev_server: ServerProcess) -> None:
    async with viewer(dev_server, "demo", Codec.Q16Z) as (ws, _):
        first = await recv_until(ws, DeltaFrame)
        started = time.monotonic()
        deltas, _ = await collect_deltas(ws, first.number + 30, seconds=5)
        elapsed = time.monotonic() - started
    numbers = [d.number for d in deltas]
    assert numbers == sorted(set(numbers))
    assert 0.6 < elapsed < 2.0  # 30 frames at 30 fps


async def test_a_live_source_takes_over_the_demo_session_and_hands_it_back(
    dev_server: ServerProcess,
) -> None:
    async with viewer(dev_server, "demo", Codec.F32) as (ws, _):
        await recv_until(ws, DeltaFrame)
        async with source(dev_server, "demo", fps=30) as src:
            await send_frames(src, range(10_000_001, 10_000_011), fps=30)
            deltas, _ = await collect_deltas(ws, 10_000_010, seconds=5)
        live = [d.number for d in deltas if d.number > 10_000_000]
        assert live == list(range(10_000_001, 10_000_011))
        # The built-in animation resumes (its frame numbers are far below the live ones).
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline:
            msg = await recv_until(ws, DeltaFrame)
            if msg.number < 10_000_000:
                break
        else:
            raise AssertionError("the demo did not resume")
