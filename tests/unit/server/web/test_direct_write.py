"""The fan-out's direct-write path: ``Mailbox.write_now`` and the hand-stepped ASGI send.

The fast path must never change what a viewer receives: frames only go straight to the
connection while the viewer's sender waits on an empty mailbox; anything else (busy sender,
queued control message, closed mailbox, cancelled sender, a failing writer) falls back to the
one-frame mailbox, and a write that meets back-pressure is finished by the sender, in order.
"""

from __future__ import annotations

import asyncio
import gc
from collections.abc import Awaitable

import pytest
from starlette.types import Message

from server.hub.mailbox import Mailbox, Packet
from server.web.ws import _write_now


def packet(n: int) -> Packet:
    return Packet(f"frame {n}".encode(), n, 0.0)


async def idle_sender(box: Mailbox) -> asyncio.Task[object]:
    """A task waiting in ``box.get()`` on an empty mailbox (the state of an idle sender)."""
    task: asyncio.Task[object] = asyncio.create_task(box.get())
    await asyncio.sleep(0)
    assert not task.done()
    return task


async def test_idle_sender_is_written_directly_and_stays_idle() -> None:
    box = Mailbox()
    written: list[bytes] = []
    box.writer = lambda data: written.append(data)
    task = await idle_sender(box)
    assert box.write_now(b"a")
    assert box.write_now(b"b")
    assert written == [b"a", b"b"]
    await asyncio.sleep(0)
    assert not task.done(), "a direct write must not wake the sender"
    box.put_control(b"status")
    assert not box.write_now(b"c"), "after a control message the sender owns the order"
    assert await task == b"status"
    assert written == [b"a", b"b"]


async def test_busy_or_unwired_sender_falls_back_to_the_mailbox() -> None:
    box = Mailbox()
    written: list[bytes] = []
    assert not box.write_now(b"x"), "no writer: mailbox only"
    box.writer = lambda data: written.append(data)
    assert not box.write_now(b"x"), "no sender waiting: mailbox only"
    assert not box.put_frame(packet(1))
    assert box.put_frame(packet(2)), "the unsent frame is replaced, never queued"
    assert box.drops == 1
    got = await box.get()
    assert isinstance(got, Packet)
    assert got.seq == 2
    assert written == []


async def test_closed_mailbox_and_cancelled_sender_are_never_written() -> None:
    box = Mailbox()
    written: list[bytes] = []
    box.writer = lambda data: written.append(data)
    task = await idle_sender(box)
    box.close(1001, "server shutting down")
    assert not box.write_now(b"late")
    assert await task is None

    box2 = Mailbox()
    box2.writer = lambda data: written.append(data)
    task2 = await idle_sender(box2)
    task2.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task2
    assert not box2.write_now(b"orphan"), "nobody would finish or follow up this write"
    assert written == []


async def test_failing_writer_leaves_the_frame_to_the_sender() -> None:
    box = Mailbox()

    def gone(data: bytes) -> None:
        raise OSError("peer gone")

    box.writer = gone
    task = await idle_sender(box)
    assert not box.write_now(b"x")
    assert not box.put_frame(packet(7))
    got = await task
    assert isinstance(got, Packet)
    assert got.seq == 7


async def test_write_that_must_wait_is_finished_by_the_sender_first() -> None:
    box = Mailbox()
    later = asyncio.get_running_loop().create_future()

    async def rest() -> None:
        await later

    pending = rest()
    box.writer = lambda data: pending
    task = await idle_sender(box)
    assert box.write_now(b"big")
    assert not box.write_now(b"next"), "the viewer is busy until the write completes"
    box.put_control(b"status")
    first = await task
    assert first is pending, "the unfinished write comes before any other message"
    later.set_result(None)
    await first
    assert await box.get() == b"status"


# --- the hand-stepped ASGI send --------------------------------------------------------------
class FakeTransport:
    """An ASGI ``send`` shaped like uvicorn's: waits while paused, then writes synchronously."""

    def __init__(self) -> None:
        self.writable = asyncio.Event()
        self.writable.set()
        self.wire: list[object] = []
        self.released = 0

    async def send(self, message: Message) -> None:
        try:
            await self.writable.wait()
        finally:
            self.released += 1
        self.wire.append(message["bytes"])


async def test_write_now_completes_synchronously_while_writable() -> None:
    t = FakeTransport()
    assert _write_now(t.send, b"one") is None
    assert t.wire == [b"one"]


async def test_write_now_under_back_pressure_resumes_in_the_awaiting_task() -> None:
    t = FakeTransport()
    t.writable.clear()
    rest = _write_now(t.send, b"held")
    assert rest is not None
    assert t.wire == []
    finisher = asyncio.create_task(_await(rest))
    await asyncio.sleep(0)
    assert not finisher.done()
    t.writable.set()
    await asyncio.wait_for(finisher, 1.0)
    assert t.wire == [b"held"]


async def test_cancelling_the_awaiting_task_cancels_the_send_cleanly() -> None:
    t = FakeTransport()
    t.writable.clear()
    rest = _write_now(t.send, b"held")
    assert rest is not None
    finisher = asyncio.create_task(_await(rest))
    await asyncio.sleep(0)
    finisher.cancel()
    with pytest.raises(asyncio.CancelledError):
        await finisher
    assert t.released == 1, "the send's own clean-up ran"
    t.writable.set()
    await asyncio.sleep(0)
    assert t.wire == []


async def test_a_write_never_awaited_is_closed_when_collected() -> None:
    t = FakeTransport()
    t.writable.clear()
    rest = _write_now(t.send, b"held")
    assert rest is not None
    del rest
    gc.collect()
    assert t.released == 1
    assert t.wire == []


async def test_write_now_raises_what_send_raises() -> None:
    async def gone(message: Message) -> None:
        raise OSError("peer gone")

    with pytest.raises(OSError, match="peer gone"):
        _write_now(gone, b"x")


async def _await(aw: Awaitable[None]) -> None:
    await aw
