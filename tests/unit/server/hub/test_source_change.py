"""A source change is a fence in each viewer's stream: every frame of the previous source comes
before the ``status`` announcing the change, none after it (PROTOCOL.md §3.7), so a viewer
that counts frame numbers afresh at each ``status`` never counts a new source's numbering as
drops of the old one."""

from __future__ import annotations

import asyncio
import time

from protocol.messages import Codec, DeltaFrame, Status
from protocol.wire import decode
from server.hub.hub import Hub
from server.hub.mailbox import Mailbox, Packet
from server.hub.metrics import Metrics
from server.hub.session import Viewer
from tests.support.hub_faces import Faces, SlowLargeFace, SmallFace, fap


async def drain(box: Mailbox) -> list[str]:
    """What the viewer's sender would send next, in order: "n=<frame>" or the status message."""
    sent: list[str] = []
    while box._frame is not None or box._control is not None:
        item = await box.get()
        data = item.data if isinstance(item, Packet) else item
        assert isinstance(data, bytes)
        message = decode(data)
        if isinstance(message, DeltaFrame):
            sent.append(f"n={message.number}")
        elif isinstance(message, Status):
            sent.append(str(message.message))
    return sent


def packet(seq: int) -> Packet:
    return Packet(b"frame %d" % seq, seq, 0.0)


async def test_a_frame_stored_before_a_control_message_goes_out_first() -> None:
    box = Mailbox()
    box.put_frame(packet(1))
    box.put_control(b"status")
    first = await box.get()
    assert isinstance(first, Packet)
    assert first.seq == 1
    assert await box.get() == b"status"


async def test_a_control_message_stored_before_a_frame_goes_out_first() -> None:
    box = Mailbox()
    box.put_control(b"status")
    box.put_frame(packet(2))
    assert await box.get() == b"status"
    second = await box.get()
    assert isinstance(second, Packet)
    assert second.seq == 2


async def test_a_busy_viewer_gets_the_old_sources_last_frame_before_the_change() -> None:
    hub = Hub(Faces(small=SmallFace()), Metrics(), offload_vertices=10)
    try:
        old = hub.attach_source("s", 30.0)
        viewer = hub.add_viewer("s", "small", Codec.F32, False)
        assert await drain(viewer.mailbox) == ["None"]  # the status on joining
        hub.publish(old, fap(2610), time.monotonic())
        hub.detach_source(old)
        assert await drain(viewer.mailbox) == ["n=2610", "source gone"]
        new = hub.attach_source("s", 30.0)
        hub.publish(new, fap(0), time.monotonic())
        assert await drain(viewer.mailbox) == ["source connected", "n=0"]
    finally:
        await hub.close()


async def test_a_frame_still_rendering_when_the_source_leaves_is_not_sent_after_it() -> None:
    slow = SlowLargeFace(seconds=5.0)
    hub = Hub(Faces(large=slow), Metrics(), offload_vertices=10)
    try:
        old = hub.attach_source("s", 30.0)
        viewer: Viewer = hub.add_viewer("s", "large", Codec.F32, False)
        await drain(viewer.mailbox)
        hub.publish(old, fap(2610), time.monotonic())
        await asyncio.sleep(0.05)  # the render is in the hub's thread, waiting on `release`
        hub.detach_source(old)
        slow.release.set()
        for _ in range(100):
            await asyncio.sleep(0.01)
            if slow.rendered:
                break
        await asyncio.sleep(0.05)
        assert slow.rendered == [2610]
        assert await drain(viewer.mailbox) == ["source gone"]
        assert old.session.latest is not None
        assert old.session.latest.frame.number == 2610, "joiners still get it as the held pose"
    finally:
        await hub.close()


async def test_frames_of_the_same_source_are_not_held_back_by_a_status() -> None:
    hub = Hub(Faces(small=SmallFace()), Metrics(), offload_vertices=10)
    try:
        lease = hub.attach_source("s", 30.0)
        viewer = hub.add_viewer("s", "small", Codec.F32, False)
        await drain(viewer.mailbox)
        hub.publish(lease, fap(1), time.monotonic())
        lease.session.broadcast_status("source connected on node b")
        hub.publish(lease, fap(2), time.monotonic())
        assert await drain(viewer.mailbox) == ["source connected on node b", "n=2"]
        assert viewer.mailbox.drops == 1, "frame 1 was replaced unsent, as before"
    finally:
        await hub.close()
