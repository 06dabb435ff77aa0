"""Write ``docker/animation.fap``: one 12-second loop of the built-in demo animation at 30 fps.

The compose file's replayer streams it (``facecast replay --loop``) into the ``live`` session.
Regenerate after changing :mod:`server.hub.demo_source`, with the venv ``make install`` made
(facecast is installed in it, so the script imports it like any other package)::

    .venv/bin/python docker/make_animation.py
"""

from __future__ import annotations

import sys
from pathlib import Path

from protocol.fapfile.writer import write_fap
from server.hub.demo_source import PERIOD, DemoAnimation

FPS = 30.0


def main() -> int:
    animation = DemoAnimation(FPS)
    frames = [animation.frame(n) for n in range(round(PERIOD * FPS))]
    out = Path(__file__).resolve().parent / "animation.fap"
    out.write_text(write_fap(frames, FPS, name="facecast_demo"), encoding="utf-8", newline="\n")
    sys.stderr.write(f"{out}: {len(frames)} frames at {FPS:g} fps\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
