"""Regression tests for the bugs the hardening suite found (RELIABILITY.md, *Open bugs*).

Each test pins one fixed behaviour at unit level (no server process): malformed FDP, mesh and
``.fap`` inputs get the package's root error naming the file and the line or item, and an
evicted session leaves nothing behind in the hub or its backend.
"""

from __future__ import annotations

import asyncio
import gc
import io
import struct
import time
import weakref
from collections.abc import Iterator
from pathlib import Path

import pytest

from protocol.errors import FapFileError
from protocol.fapfile import FapReader, Quirk, read_fap
from protocol.frame import FapFrame
from protocol.messages import FapMessage, encode
from server.backend import MemoryBackend, MemoryBroker, SourceInfo
from server.backend_redis import RedisBackend
from server.errors import FdpError, MeshError
from server.fdp_formats import parse_fdp_file
from server.hub import Hub
from server.mesh import load_mesh
from server.metrics import Metrics

MASK = " ".join(["0", "0", "1"] + ["0"] * 65)
GOOD_FAP = f"2.1 name 25 2\n{MASK}\n0 100\n{MASK}\n1 200\n"


# --- FDP files -----------------------------------------------------------------------------------
def _fdp(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_deeply_nested_json_is_an_fdp_error_naming_the_file(tmp_path: Path) -> None:
    path = _fdp(tmp_path, "deep.json", '{"comment": ' + "[" * 100_000 + "]" * 100_000 + "}")
    with pytest.raises(FdpError, match="nested too deeply") as info:
        parse_fdp_file(path)
    assert str(path) in str(info.value)


def test_json_integer_beyond_the_conversion_limit_is_an_fdp_error(tmp_path: Path) -> None:
    path = _fdp(tmp_path, "big.json", '{"format": "facecast-fdp/1", "x": ' + "9" * 5000 + "}")
    with pytest.raises(FdpError) as info:
        parse_fdp_file(path)
    assert str(path) in str(info.value)


def test_profile_id_with_a_non_ascii_digit_is_an_fdp_error(tmp_path: Path) -> None:
    # "²".isdigit() is True but int("²") raises ValueError
    path = _fdp(tmp_path, "p.json", '{"format": "facecast-fdp/1", "visemes": {"\u00b2": {}}}')
    with pytest.raises(FdpError, match="visemes"):
        parse_fdp_file(path)


def test_xface_indices_that_are_not_integers_name_the_item(tmp_path: Path) -> None:
    path = _fdp(
        tmp_path,
        "a.fdp",
        '<xfdp><fdp name="2.1" index="3" affects="face"><indices>1 2 x</indices></fdp></xfdp>',
    )
    with pytest.raises(FdpError) as info:
        parse_fdp_file(path)
    message = str(info.value)
    assert str(path) in message
    assert "<fdp name='2.1'> #1 <indices>" in message
    assert "not integers" in message


def test_greta_group_count_beyond_the_conversion_limit_is_an_fdp_error(tmp_path: Path) -> None:
    path = _fdp(tmp_path, "g_FDPs.txt", f"#START\nGROUP 2 {'9' * 5000}\nEND\n")
    with pytest.raises(FdpError, match=":2: expected 'GROUP"):
        parse_fdp_file(path)


# --- meshes --------------------------------------------------------------------------------------
def _binary_stl(triangles: int) -> bytes:
    header = b"binary".ljust(80, b" ") + struct.pack("<I", triangles)
    rows = []
    for t in range(triangles):
        corners = (0.0, 0.0, float(t), 1.0, 0.0, float(t), 0.0, 1.0, float(t))
        rows.append(struct.pack("<12fH", 0.0, 0.0, 1.0, *corners, 0))
    return header + b"".join(rows)


ASCII_STL = (
    b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\n"
    b"endloop\nendfacet\nendsolid x\n"
)


def test_valid_binary_and_ascii_stl_still_load(tmp_path: Path) -> None:
    binary = tmp_path / "b.stl"
    binary.write_bytes(_binary_stl(2))
    assert load_mesh(binary).face_count == 2
    ascii_stl = tmp_path / "a.stl"
    ascii_stl.write_bytes(ASCII_STL)
    assert load_mesh(ascii_stl).face_count == 1


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (
            _binary_stl(2)[:-7],
            "declares 2 triangles (84 + 50 x 2 = 184 bytes) but the file has 177",
        ),
        (_binary_stl(1)[:80] + struct.pack("<I", 2**31) + _binary_stl(1)[84:], "2147483648"),
        (b"\x01\x02garbage", "9 bytes is shorter than the 84-byte header"),
        (b"solid caf\xe9\n" + bytes(200), "not UTF-8 text (byte 0xe9 at offset 9)"),
    ],
    ids=["truncated", "2^31 triangles", "tiny garbage", "solid but not text"],
)
def test_malformed_stl_says_what_is_wrong(tmp_path: Path, content: bytes, expected: str) -> None:
    path = tmp_path / "m.stl"
    path.write_bytes(content)
    with pytest.raises(MeshError) as info:
        load_mesh(path)
    message = str(info.value)
    assert message.startswith(f"{path}: "), message
    assert expected in message, message
    assert "module" not in message.lower()


OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\n"


def test_obj_face_line_with_two_vertices_names_the_line(tmp_path: Path) -> None:
    path = tmp_path / "cut.obj"
    path.write_text(OBJ.replace("f 1 2 3", "f 1/1 2/2"), encoding="utf-8")
    with pytest.raises(MeshError, match=r"cut\.obj: line 5: face has 2 vertex references"):
        load_mesh(path)


def test_obj_quads_and_triangles_still_load(tmp_path: Path) -> None:
    path = tmp_path / "quad.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n", encoding="utf-8")
    assert load_mesh(path).face_count == 2


# --- .fap files ----------------------------------------------------------------------------------
def _strict_stream(data: bytes) -> io.TextIOWrapper:
    return io.TextIOWrapper(io.BytesIO(data), encoding="utf-8", newline="")


@pytest.mark.parametrize("line", [1, 3, 5])
def test_latin1_bytes_through_a_strict_utf8_stream_name_their_line(line: int) -> None:
    lines = GOOD_FAP.splitlines(keepends=True)
    lines[line - 1] = (
        lines[line - 1].replace("0", "\u00e9", 1) if line > 1 else "2.1 caf\u00e9 25 2\n"
    )
    data = "".join(lines).encode("latin-1")
    with pytest.raises(FapFileError, match="not UTF-8 text") as info:
        list(FapReader.from_stream(_strict_stream(data), "l1.fap"))
    assert info.value.line == line
    assert info.value.source == "l1.fap"


def test_latin1_far_into_a_long_stream_is_found_past_the_first_chunk() -> None:
    frames = "".join(f"{MASK}\n{n} 100\n" for n in range(400))  # ~60 KB: several chunks
    data = (f"2.1 name 25 400\n{frames}".encode() + b"\xe9\n").replace(b"\n\xe9", b"\n1 \xe9")
    bad_line = data.count(b"\n", 0, data.index(b"\xe9")) + 1
    with pytest.raises(FapFileError) as info:
        list(FapReader.from_stream(_strict_stream(data), "long.fap"))
    assert info.value.line == bad_line


def test_short_header_of_numbers_is_still_a_quirk() -> None:
    fap = read_fap(f"960\n{MASK}\n0 100\n", "semaine.fap")
    assert len(fap.frames) == 1
    assert Quirk.SHORT_HEADER in fap.counts


@pytest.mark.parametrize(
    "data",
    [bytes([0x8F, 0x3C, 0xE1, 0x9A, 0x07, 0xFF, 0x6B, 0x30, 0xC4, 0x12]), b"PK\x03\x04 x"],
)
def test_short_header_that_is_not_numbers_is_refused(data: bytes) -> None:
    with pytest.raises(FapFileError, match="is not a number") as info:
        read_fap(data, "garbage.fap")
    assert info.value.line == 1


# --- evicted sessions ----------------------------------------------------------------------------
class _NoFaces:
    def ready_face(self, face_id: str) -> None:
        return None


@pytest.fixture
def no_cyclic_gc() -> Iterator[None]:
    """What the server's raised GC thresholds amount to between two full collections."""
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()


@pytest.mark.usefixtures("no_cyclic_gc")
async def test_an_evicted_session_is_freed_without_the_cyclic_collector() -> None:
    hub = Hub(_NoFaces(), Metrics(), max_sessions=4)
    try:
        refs = [weakref.ref(hub.session(f"s{i}")) for i in range(40)]  # 36 evictions
        await asyncio.sleep(0)  # the cancelled processors run their cancellation
        await asyncio.sleep(0)  # and the done callbacks run
        alive = [i for i, ref in enumerate(refs) if ref() is not None]
        assert alive == [36, 37, 38, 39]
    finally:
        await hub.close()


async def test_eviction_tells_the_backend_to_forget_the_session() -> None:
    forgotten: list[str] = []

    class Spy(MemoryBackend):
        def forget(self, session: str) -> None:
            forgotten.append(session)
            super().forget(session)

    hub = Hub(_NoFaces(), Metrics(), max_sessions=2, backend=Spy("spy"))
    try:
        for name in ("a", "b", "c", "d"):
            hub.session(name)
        assert forgotten == ["a", "b"]
        assert sorted(hub.sessions) == ["c", "d"]
    finally:
        await hub.close()


def _fap_bytes(number: int) -> bytes:
    frame = FapFrame.from_mapping({3: float(number)}, number=number, timestamp=time.time())
    return encode(FapMessage(frame))


async def test_memory_backend_forget_keeps_what_other_nodes_still_use() -> None:
    broker = MemoryBroker()
    a, b = MemoryBackend("a", broker), MemoryBackend("b", broker)
    a.publish("watched", _fap_bytes(1))
    await b.watch("watched")
    a.publish("sourced", _fap_bytes(2))
    assert await b.claim_source("sourced", SourceInfo("b", 30.0)) is None
    a.publish("idle", _fap_bytes(3))
    await a.watch("idle")
    for session in ("watched", "sourced", "idle"):
        a.forget(session)
    assert "watched" in broker.latest  # b's viewers watch it
    assert broker.sources["sourced"].node == "b"  # b's claim is b's
    assert "sourced" in broker.latest
    assert "idle" not in broker.latest
    assert "idle" not in broker.watchers
    b.forget("watched")
    b.forget("sourced")
    assert broker.latest == {}
    assert broker.watchers == {}
    assert broker.sources == {}


async def test_redis_backend_forget_drops_this_nodes_state_only() -> None:
    backend = RedisBackend("redis://127.0.0.1:1/0", "n1")  # never started: no connection made
    try:
        backend._watched.add("s")
        backend._remote["s"] = SourceInfo("n2", 30.0)
        backend._held["s"] = b"claim"
        backend.forget("s")
        backend.forget("never-seen")
        assert backend._watched == set()
        assert backend._remote == {}
        assert backend._held == {}
        await asyncio.gather(*backend._pending)  # the release is a no-op while Redis is down
    finally:
        await backend.close()


async def test_a_pinned_session_is_never_evicted() -> None:
    # The demo session is idle for a tick whenever a live source leaves it: a session
    # arriving then used to evict it, and the demo could never come back into a full hub.
    hub = Hub(_NoFaces(), Metrics(), max_sessions=2)
    try:
        hub.pin("demo")
        hub.session("demo")
        for name in ("a", "b", "c"):
            hub.session(name)
        assert sorted(hub.sessions) == ["c", "demo"]
    finally:
        await hub.close()


def test_a_recording_whose_header_cannot_be_rewritten_still_closes_its_files(
    tmp_path: Path,
) -> None:
    # A full disk failing the header rewrite used to leave both files open (the descriptor
    # leak that finishing recordings per source removes).
    from server.recording import _close_track, _Track

    class FullDisk:
        frames_written = 3

        def close(self) -> None:
            raise OSError(28, "No space left on device")

    fap = (tmp_path / "r.fap").open("w", encoding="utf-8")
    sidecar = (tmp_path / "r.jsonl").open("w", encoding="utf-8")
    _close_track(_Track(fap, sidecar, FullDisk(), tmp_path / "r.fap"))  # type: ignore[arg-type]
    assert fap.closed
    assert sidecar.closed


def test_a_face_whose_warm_up_fails_is_failed_not_loading_forever() -> None:
    # The warm-up (first deforms: compiled kernels) ran outside the error handling: a face
    # that failed there stayed "loading" for ever and its id could never be retried.
    from server.uploads import FaceRegistry

    class Broken:
        vertex_count = 3

        def deform_into(self, frame: object, out: object) -> object:
            raise MemoryError

    registry = FaceRegistry()
    entry = registry.reserve("broken", "upload")
    entry.hide = "/srv/facecast/uploads/broken/"
    with pytest.raises(MemoryError):
        registry.load_now(entry, lambda progress: Broken())  # type: ignore[arg-type,return-value]
    assert entry.state == "failed"
    assert entry.error == "MemoryError"
    assert registry.ready_face("broken") is None


def test_load_errors_hide_the_upload_folder() -> None:
    from server.errors import MeshError
    from server.uploads import FaceRegistry

    def fails(progress: object) -> object:
        raise MeshError("/srv/facecast/uploads/scan/mesh.obj: no triangle geometry found")

    registry = FaceRegistry()
    entry = registry.reserve("scan", "upload")
    entry.hide = "/srv/facecast/uploads/scan/"
    with pytest.raises(MeshError):
        registry.load_now(entry, fails)  # type: ignore[arg-type]
    assert entry.error == "mesh.obj: no triangle geometry found"


def test_stale_unfinished_cache_writes_are_swept(tmp_path: Path) -> None:
    import os

    from server.cache import sweep_stale_temporaries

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
