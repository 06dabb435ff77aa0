"""Choosing the importer by content: sniff_format."""

from __future__ import annotations

import pytest

from server.core.fdp.formats import sniff_format
from server.errors import FdpError


def test_sniff() -> None:
    assert sniff_format('  {"format": 1}') == "json"
    assert sniff_format('<?xml version="1.0"?>\n<xfdp>') == "xface"
    assert sniff_format("#START\n") == "greta"
    with pytest.raises(FdpError):
        sniff_format("1.0 candide3.fdp 0 0 0 0 0 0")
