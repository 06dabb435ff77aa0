"""Hypothesis: write → read is the identity, quirky renderings read the same, and no input
makes the reader raise anything but FapFileError."""

from __future__ import annotations

import contextlib
import io
from dataclasses import replace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.errors import FapFileError
from protocol.fapfile.quirks import FapWarning
from protocol.fapfile.reader import FapReader, read_fap
from protocol.fapfile.writer import (
    WRITER_FPS_ROUNDED,
    FapWriter,
    header_fps,
    sanitize_name,
    write_fap,
)
from protocol.faps import BLEND_MAX, EXPRESSIONS, FAPS, LOW_LEVEL_FAPS, NUM_FAPS, VISEMES
from protocol.frame import Expression, FapFrame, Viseme

visemes = st.builds(
    Viseme,
    st.integers(0, len(VISEMES) - 1),
    st.integers(0, len(VISEMES) - 1),
    st.integers(0, BLEND_MAX),
    st.integers(0, 1),
)
expressions = st.builds(
    Expression,
    st.integers(0, len(EXPRESSIONS) - 1),
    st.integers(0, BLEND_MAX),
    st.integers(0, len(EXPRESSIONS) - 1),
    st.integers(0, BLEND_MAX),
    st.integers(0, 1),
    st.integers(0, 1),
)


@st.composite
def low_level_values(draw: st.DrawFn) -> dict[int, float]:
    """Integer values inside each FAP's I-frame range, on a random subset of FAPs."""
    faps = draw(st.sets(st.sampled_from(LOW_LEVEL_FAPS)))
    values: dict[int, float] = {}
    for number in faps:
        lo, hi = FAPS[number - 1].value_range
        values[number] = float(draw(st.integers(lo, hi)))
    return values


fps_values = st.one_of(
    st.sampled_from([25.0, 30.0, 5.0, 2.0, 29.97, 12.5, 60.0]),
    st.floats(min_value=0.01, max_value=1000.0, allow_nan=False, allow_infinity=False),
)


@st.composite
def recordings(draw: st.DrawFn) -> tuple[list[FapFrame], float]:
    fps = draw(fps_values)
    count = draw(st.integers(0, 6))
    frames = [
        FapFrame.from_mapping(
            draw(low_level_values()),
            viseme=draw(st.none() | visemes),
            expression=draw(st.none() | expressions),
            number=index,
            # the header carries the rate as an integer, and the reader times frames by it
            timestamp=index / header_fps(fps),
        )
        for index in range(count)
    ]
    return frames, fps


@settings(max_examples=150, deadline=None)
@given(recordings(), st.text(max_size=20))
def test_write_then_read_is_identity(recording: tuple[list[FapFrame], float], name: str) -> None:
    frames, fps = recording
    notes: list[FapWarning] = []
    text = write_fap(frames, fps, name, notes=notes)
    assert [n.code for n in notes] == ([] if fps == header_fps(fps) else [WRITER_FPS_ROUNDED])
    fap_file = read_fap(text, source="prop", strict=True)
    assert fap_file.frames == frames
    assert fap_file.header.fps == header_fps(fps)
    assert text.split("\n", 1)[0].split()[2] == str(header_fps(fps))
    assert fap_file.header.name == sanitize_name(name)
    assert fap_file.header.declared_frames == len(frames)
    assert fap_file.warnings == []


@settings(max_examples=60, deadline=None)
@given(recordings())
def test_incremental_writer_matches_write_fap(recording: tuple[list[FapFrame], float]) -> None:
    frames, fps = recording
    stream = io.StringIO()
    with FapWriter(stream, fps, "rec", notes=[]) as writer:
        for frame in frames:
            writer.write(frame)
    text = stream.getvalue()
    expected = write_fap(frames, fps, "rec", notes=[])
    assert text.split("\n", 1)[1] == expected.split("\n", 1)[1]
    assert read_fap(text, strict=True).frames == frames


@st.composite
def quirky_rendering(draw: st.DrawFn, frames: list[FapFrame], fps: float) -> str:
    """The frames written the way other tools do: each quirk switched on at random."""
    eol = draw(st.sampled_from(["\n", "\r\n"]))
    sep = draw(st.sampled_from([" ", "\t", "  "]))
    trailing = draw(st.sampled_from(["", " ", "\t"]))
    mask69 = draw(st.booleans())
    comments = draw(st.booleans())
    spaced_name = draw(st.booleans())
    name = "C:\\Program Files\\x y" if spaced_name else "plain"
    lines = []
    if comments:
        lines.append("# written by hand")
    lines.append(f"2.1 {name} {fps!r} {len(frames)}")
    for index, frame in enumerate(frames):
        mask = ["1" if bit else "0" for bit in frame.mask] + (["0"] if mask69 else [])
        lines.append(sep.join(mask) + trailing)
        fields: list[str] = [str(index)]
        if frame.viseme is not None:
            fields.extend(str(v) for v in frame.viseme.fields())
        if frame.expression is not None:
            fields.extend(str(v) for v in frame.expression.fields())
        fields.extend(str(int(frame.values[i])) for i in range(2, NUM_FAPS) if frame.mask[i])
        lines.append(sep.join(fields) + (" # note" if comments else trailing))
    final = eol if draw(st.booleans()) else ""
    return eol.join(lines) + final


@settings(max_examples=150, deadline=None)
@given(st.data(), recordings())
def test_quirky_renderings_read_like_the_standard_form(
    data: st.DataObject, recording: tuple[list[FapFrame], float]
) -> None:
    frames, fps = recording
    text = data.draw(quirky_rendering(frames, fps))
    fap_file = read_fap(text, source="quirky")
    # Other tools' headers may carry a fractional rate; the reader times frames by it as is.
    assert fap_file.fps == fps
    assert fap_file.frames == [replace(f, timestamp=i / fps) for i, f in enumerate(frames)]
    normalised = write_fap(fap_file.frames, fap_file.fps, fap_file.header.name, notes=[])
    assert read_fap(normalised, strict=True).frames == frames


FAP_ALPHABET = st.sampled_from(list("0123456789 \t\r\n#.-+eEnaifx"))


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.text(), st.text(alphabet=FAP_ALPHABET)), st.booleans())
def test_arbitrary_text_raises_only_fap_file_error(text: str, strict: bool) -> None:
    try:
        fap_file = read_fap(text, source="fuzz", strict=strict)
    except FapFileError as exc:
        error: FapFileError | None = exc
    else:
        error = None
        for frame in fap_file.frames:
            assert frame.values.shape == (NUM_FAPS,)
            assert np.all(np.isfinite(frame.values))
    if error is not None:
        assert str(error).startswith("fuzz")


@st.composite
def mutated_files(draw: st.DrawFn) -> str:
    """A valid file with a few characters replaced, inserted or deleted (reaches deep states)."""
    frames, fps = draw(recordings())
    text = list(write_fap(frames, fps, "m", notes=[]))
    for _ in range(draw(st.integers(1, 4))):
        if not text:
            break
        at = draw(st.integers(0, len(text) - 1))
        action = draw(st.sampled_from(["replace", "insert", "delete"]))
        char = draw(FAP_ALPHABET)
        if action == "replace":
            text[at] = char
        elif action == "insert":
            text.insert(at, char)
        else:
            del text[at]
    return "".join(text)


@settings(max_examples=300, deadline=None)
@given(mutated_files(), st.booleans())
def test_mutated_files_raise_only_fap_file_error(text: str, strict: bool) -> None:
    source = None
    try:
        list(FapReader(io.StringIO(text, newline=""), "mutated", strict))
    except FapFileError as exc:
        source = exc.source
    assert source in (None, "mutated")


@settings(max_examples=100, deadline=None)
@given(st.binary())
def test_arbitrary_bytes_raise_only_fap_file_error(data: bytes) -> None:
    with contextlib.suppress(FapFileError):
        read_fap(data)
