"""``event_loop``: which asyncio loop ``facecast serve`` runs on, and the errors it gives."""

from __future__ import annotations

import asyncio
import builtins
from typing import Any

import pytest

from server.cli.serve import loop_factory
from server.config import load_config
from server.errors import ConfigError


def test_asyncio_means_the_standard_loop() -> None:
    assert loop_factory("asyncio") is None


def test_auto_and_uvloop_run_a_uvloop_loop_when_installed() -> None:
    uvloop = pytest.importorskip("uvloop")
    for choice in ("auto", "uvloop"):
        factory = loop_factory(choice)
        assert factory is not None
        with asyncio.Runner(loop_factory=factory) as runner:
            loop = runner.get_loop()
            assert isinstance(loop, uvloop.Loop)
            assert runner.run(asyncio.sleep(0, result=7)) == 7


def test_without_uvloop_auto_falls_back_and_uvloop_says_what_to_do(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    real_import = builtins.__import__

    def no_uvloop(name: str, *args: Any, **kwargs: Any) -> Any:
        if name == "uvloop":
            raise ImportError("no uvloop here")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_uvloop)
    assert loop_factory("auto") is None
    with pytest.raises(ConfigError, match="pip install uvloop"):
        loop_factory("uvloop")


def test_the_setting_is_checked_and_read_from_the_environment() -> None:
    assert load_config(None, env={}).event_loop == "auto"
    assert load_config(None, env={"FACECAST_EVENT_LOOP": "asyncio"}).event_loop == "asyncio"
    with pytest.raises(ConfigError, match="event_loop"):
        load_config(None, env={"FACECAST_EVENT_LOOP": "tokio"})
