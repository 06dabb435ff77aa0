"""The app's state is built once per run and never outlives it."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from server.config import ServerConfig
from server.web.app import create_app
from server.web.lifecycle import _supervised


async def test_each_lifespan_gets_a_fresh_state_and_clears_it() -> None:
    # An app served twice (a restarted embedding, two test clients) must not get the first
    # run's stopped state back: its hub closed, its weights processes shut, its folder gone.
    app = create_app(ServerConfig(demo=False), faces={})
    async with app.router.lifespan_context(app):
        first = app.state.facecast
        assert first is not None
        assert first.weights_processes is not None
        assert not first.weights_processes.closed
    assert app.state.facecast is None
    assert first.weights_processes.closed
    async with app.router.lifespan_context(app):
        second = app.state.facecast
        assert second is not None
        assert second is not first
        assert second.weights_processes is not None
        assert not second.weights_processes.closed
    assert app.state.facecast is None


async def test_shutdown_goes_on_past_a_failed_step(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    # A task that died (the demo, say) and a hub that fails to close must not keep the
    # recordings from being closed: their headers get their frame counts only then.
    config = ServerConfig(demo=False, record_dir=tmp_path / "rec", weights_processes=0)
    app = create_app(config, faces={})
    closed: list[str] = []
    async with app.router.lifespan_context(app):
        st = app.state.facecast
        assert st is not None
        assert st.recorder is not None

        async def doomed() -> None:
            raise RuntimeError("the animation fell over")

        st.tasks.append(_supervised(doomed(), "doomed"))
        await asyncio.sleep(0.01)
        assert "task doomed died" in caplog.text  # said at once, not at shutdown
        real_close = st.hub.close

        async def failing_close() -> None:
            await real_close()
            raise RuntimeError("the hub would not close")

        monkeypatch.setattr(st.hub, "close", failing_close)
        monkeypatch.setattr(st.recorder, "close", lambda: closed.append("recorder"))
    assert closed == ["recorder"]
    assert "shutdown: closing the sessions failed; going on" in caplog.text
    assert app.state.facecast is None
