"""What a load test leaves behind: the JSON report and a plot of fps and latency.

Reports get pasted and committed, so they never hold a credential (:func:`redacted`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from client.errors import ClientError
from client.load.held import HELD_FPS


def redacted(token: str | None) -> str | None:
    """What a report shows for a token: ``"***"`` when one was given, else None."""
    return "***" if token else None


def plot_path(path: Path) -> Path:
    """Where :func:`write_plot` writes ``path``: as given, or with ``.png`` when it has no suffix.

    Raises:
        ClientError: a suffix matplotlib cannot write (checked before a long run, not after).
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backend_bases import FigureCanvasBase

    path = path if path.suffix else path.with_name(path.name + ".png")
    formats = FigureCanvasBase.get_supported_filetypes()
    if path.suffix[1:].lower() not in formats:
        raise ClientError(
            f"--plot {path}: matplotlib cannot write {path.suffix} files; use one of "
            f"{', '.join('.' + f for f in sorted(formats))}"
        )
    return path


def write_plot(report: dict[str, Any], path: Path) -> Path:
    """Delivered fps and latency percentiles against viewers (matplotlib, Agg).

    The format follows the suffix (``.png``, ``.svg``, ``.pdf`` ...); a path without one gets
    ``.png`` (:func:`plot_path`). Returns the path written.
    """
    path = plot_path(path)
    import matplotlib.pyplot as plt

    steps = report["steps"]
    x = [s["viewers"] for s in steps]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 7), sharex=True)
    ax1.plot(x, [s["fps_median"] for s in steps], "o-", label="median")
    ax1.plot(x, [s["fps_p5"] for s in steps], "s--", label="p5")
    ax1.axhline(HELD_FPS, color="grey", lw=0.8, ls=":", label=f"{HELD_FPS} fps")
    ax1.set_ylabel("delivered fps per viewer")
    ax1.legend(loc="lower left")
    ax1.grid(alpha=0.3)
    for q in ("p50", "p95", "p99"):
        ax2.plot(x, [s["latency_ms"][q] or math.nan for s in steps], "o-", label=q)
    ax2.axhline(
        report["criterion"]["latency_p99_max_ms"], color="grey", lw=0.8, ls=":", label="p99 bound"
    )
    ax2.set_ylabel("latency (ms)")
    ax2.set_xlabel("viewers")
    ax2.set_yscale("log")
    ax2.legend(loc="upper left")
    ax2.grid(alpha=0.3)
    held = report["max_viewers_held"]
    fig.suptitle(f"facecast load test — held at 30 fps: {held if held else 'none'}")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, format=path.suffix[1:].lower())
    plt.close(fig)
    return path


def write_json(report: dict[str, Any], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2, sort_keys=False) + "\n", encoding="utf-8")
