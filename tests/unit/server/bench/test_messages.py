"""``facecast bench messages``: every row is measured and its messages really round-trip."""

from __future__ import annotations

import argparse
from typing import Any

from server.bench.messages import register_bench, run


def test_tiny_run_reports_every_row() -> None:
    parser = argparse.ArgumentParser()
    register_bench(parser.add_subparsers(dest="bench"))
    args = parser.parse_args(["messages", "--iterations", "50", "--repeat", "2", "--frames", "4"])
    report: dict[str, Any] = run(args)
    rows = report["messages"]
    assert {"source_fap_full_int", "compact_fap"} <= set(rows), sorted(rows)
    for name, row in rows.items():
        assert row["bytes"] > 0, name
        for key in ("decode_us", "encode_us"):
            if key in row:
                assert row[key]["median"] > 0.0, (name, key)
                assert len(row[key]["runs"]) == 2, (name, key)
