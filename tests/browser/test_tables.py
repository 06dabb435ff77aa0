"""The JSON tables the page reads are generated from the Python sources and must be fresh."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

from protocol.faps import FAP_GROUPS, FAPS, fap

ROOT = Path(__file__).resolve().parents[2]
TOOL = ROOT / "client" / "web" / "tools" / "gen_tables.py"


def _tool() -> ModuleType:
    spec = importlib.util.spec_from_file_location("gen_tables", TOOL)
    assert spec is not None
    assert spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("gen_tables", module)
    spec.loader.exec_module(module)
    return module


def test_generated_tables_are_fresh() -> None:
    tool = _tool()
    stale = tool.stale()
    assert not stale, (
        f"{[str(p.relative_to(ROOT)) for p in stale]} are stale: run "
        ".venv/bin/python client/web/tools/gen_tables.py"
    )


def test_fap_table_carries_the_protocol_table() -> None:
    table = json.loads((ROOT / "client" / "web" / "src" / "fap_table.json").read_text("utf-8"))
    assert [f["number"] for f in table["faps"]] == [f.number for f in FAPS]
    jaw = table["faps"][fap("open_jaw").index]
    assert (jaw["name"], jaw["fapu"], jaw["axis"], jaw["sign"]) == ("open_jaw", "MNS", 1, -1)
    assert {g["group"]: g["faps"] for g in table["groups"]} == {
        g: list(numbers) for g, (_, numbers) in FAP_GROUPS.items()
    }


def test_stale_file_is_detected(tmp_path: Path) -> None:
    tool = _tool()
    target = tmp_path / "fap_table.json"
    target.write_text("{}\n", encoding="utf-8")
    original = tool.FAP_TABLE
    try:
        tool.FAP_TABLE = target  # type: ignore[attr-defined]
        assert target in tool.stale()
    finally:
        tool.FAP_TABLE = original  # type: ignore[attr-defined]
