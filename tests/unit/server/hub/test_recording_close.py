"""A recording whose header cannot be rewritten still closes its files."""

from __future__ import annotations

from pathlib import Path


def test_a_recording_whose_header_cannot_be_rewritten_still_closes_its_files(
    tmp_path: Path,
) -> None:
    # A full disk failing the header rewrite used to leave both files open (the descriptor
    # leak that finishing recordings per source removes).
    from server.hub.recording import _close_track, _Track

    class FullDisk:
        frames_written = 3

        def close(self) -> None:
            raise OSError(28, "No space left on device")

    fap = (tmp_path / "r.fap").open("w", encoding="utf-8")
    sidecar = (tmp_path / "r.jsonl").open("w", encoding="utf-8")
    _close_track(_Track(fap, sidecar, FullDisk(), tmp_path / "r.fap"))  # type: ignore[arg-type]
    assert fap.closed
    assert sidecar.closed
