"""A session's fan-out: faces are independent. A face whose deformation fails is failed alone
(its viewers closed with 1011, the registry told), and a slow large face drops its own frames
while the session's other faces deliver every frame at once."""

from __future__ import annotations

import asyncio
import time

from protocol.messages import Codec, DeltaFrame
from protocol.wire import decode
from server.hub.hub import Hub
from server.hub.mailbox import Packet
from server.hub.metrics import Metrics
from server.hub.session import Viewer
from tests.support.hub_faces import BrokenFace, Faces, SlowLargeFace, SmallFace, fap


def received(viewer: Viewer) -> list[int]:
    """Frame numbers of the deltas waiting in ``viewer``'s mailbox, taken out of it."""
    numbers = []
    box = viewer.mailbox
    for data in (box._control, box._frame):  # what the fan-out left for a viewer not sending
        item = data.data if isinstance(data, Packet) else data
        if item is not None:
            message = decode(item)
            if isinstance(message, DeltaFrame):
                numbers.append(message.number)
    box._control = box._frame = None
    return numbers


async def test_a_face_that_fails_is_failed_alone() -> None:
    faces = Faces(good=SmallFace(), bad=BrokenFace())
    hub = Hub(faces, Metrics(), offload_vertices=10)
    try:
        lease = hub.attach_source("s", 30.0)
        good = hub.add_viewer("s", "good", Codec.Q16, False)
        bad = hub.add_viewer("s", "bad", Codec.Q16, False)
        for n in range(1, 6):
            hub.publish(lease, fap(n), time.monotonic())
            assert received(good) == [n], "the good face's viewers get every frame"
        assert bad.mailbox.closed
        assert bad.mailbox.close_code == 1011
        assert "'bad' cannot be deformed" in bad.mailbox.close_reason
        assert not good.mailbox.closed
        assert set(faces.failed) == {"bad"}
    finally:
        await hub.close()


async def test_a_slow_large_face_drops_its_own_frames_not_the_others() -> None:
    slow = SlowLargeFace(seconds=0.3)
    hub = Hub(Faces(small=SmallFace(), large=slow), Metrics(), offload_vertices=10)
    try:
        lease = hub.attach_source("s", 30.0)
        small = hub.add_viewer("s", "small", Codec.F32, False)
        large = hub.add_viewer("s", "large", Codec.F32, False)
        for n in range(1, 11):
            hub.publish(lease, fap(n), time.monotonic())
            # the small face's frame is out before publish returns, render or no render
            assert received(small) == [n]
            await asyncio.sleep(0.01)
        slow.release.set()
        for _ in range(100):
            await asyncio.sleep(0.02)
            if slow.rendered and slow.rendered[-1] == 10:
                break
        assert slow.rendered[0] == 1
        assert slow.rendered[-1] == 10, "the newest frame is always rendered in the end"
        assert len(slow.rendered) < 10, "frames that came while it rendered were skipped"
        assert received(large) == [10]
        assert lease.session.skipped == 10 - len(slow.rendered)
    finally:
        await hub.close()


async def test_a_viewer_joining_a_large_face_gets_the_held_pose() -> None:
    slow = SlowLargeFace(seconds=0.0)
    hub = Hub(Faces(large=slow), Metrics(), offload_vertices=10)
    try:
        lease = hub.attach_source("s", 30.0)
        hub.publish(lease, fap(7), time.monotonic())  # nobody watches: nothing is rendered
        assert slow.rendered == []
        late = hub.add_viewer("s", "large", Codec.F32, False)
        for _ in range(100):
            await asyncio.sleep(0.01)
            if late.mailbox._frame is not None:
                break
        assert received(late) == [7]
    finally:
        await hub.close()


async def test_a_failed_face_closes_its_viewers_in_every_session() -> None:
    faces = Faces(bad=BrokenFace())
    hub = Hub(faces, Metrics(), offload_vertices=10)
    try:
        first = hub.attach_source("one", 30.0)
        second = hub.attach_source("two", 30.0)
        here = hub.add_viewer("one", "bad", Codec.Q16, False)
        there = hub.add_viewer("two", "bad", Codec.Q16, False)
        hub.publish(first, fap(1), time.monotonic())  # fails in session one
        assert here.mailbox.closed
        assert not there.mailbox.closed
        hub.publish(second, fap(1), time.monotonic())  # session two learns it from the registry
        assert there.mailbox.closed
        assert there.mailbox.close_code == 1011
    finally:
        await hub.close()


async def test_render_state_goes_with_the_last_viewer_of_a_face() -> None:
    hub = Hub(Faces(small=SmallFace()), Metrics(), offload_vertices=10)
    try:
        lease = hub.attach_source("s", 30.0)
        viewer = hub.add_viewer("s", "small", Codec.Q16, False)
        hub.publish(lease, fap(1), time.monotonic())
        fanout = lease.session.fanout
        assert fanout._renderers
        assert fanout._latest
        hub.remove_viewer(viewer)
        assert not fanout._renderers
        assert not fanout._latest
    finally:
        await hub.close()
