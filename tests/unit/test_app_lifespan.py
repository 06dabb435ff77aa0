"""The app's state is built once per run and never outlives it."""

from __future__ import annotations

from server.app import create_app
from server.config import ServerConfig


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
