"""Where the suite finds the repository, its own test data and the optional shared data."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
"""The repository's top folder."""

DATA = ROOT / "tests" / "data"
"""Small test inputs kept in the repository (``.fap`` files, tracking tables)."""

SAMPLES = ROOT / "docs" / "samples"
"""The sample files the README uses, shipped with their licences (the Greta head, Xface .fap)."""

WEB = ROOT / "client" / "web"
"""The web client (its ``node_modules`` exist after ``make install``)."""
