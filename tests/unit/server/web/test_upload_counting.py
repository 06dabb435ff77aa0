"""An upload's body is counted as it arrives: a declared length is only a claim."""

from __future__ import annotations

import pytest
from starlette.types import Message

from server.loading.registry import UploadError
from server.web.uploads import _counted


async def test_the_body_is_refused_as_soon_as_it_passes_the_limit() -> None:
    chunks: list[Message] = [
        {"type": "http.request", "body": b"x" * 600, "more_body": True},
        {"type": "http.request", "body": b"x" * 600, "more_body": True},
        {"type": "http.request", "body": b"x" * 600, "more_body": False},
    ]
    served = iter(chunks)

    async def receive() -> Message:
        return next(served)

    counted = _counted(receive, limit=1000)
    assert (await counted())["body"] == b"x" * 600
    with pytest.raises(UploadError, match="larger than the limit of 1000 bytes") as info:
        await counted()
    assert info.value.status == 413
    assert next(served)["more_body"] is False  # the rest was never asked for


async def test_a_body_within_the_limit_passes_unchanged() -> None:
    message: Message = {"type": "http.request", "body": b"ok", "more_body": False}

    async def receive() -> Message:
        return message

    assert await _counted(receive, limit=2)() is message
