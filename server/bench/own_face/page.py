"""What ``bench own-face`` does in the page, as a user would, timed: drop the head's files on the
drop zone, wait for the server to tag it and for the page to show it with its points, drag a
point over the surface, wait for the draft's heat-map, press Save FDP, and wait for the
rebuilt face on screen.

Chromium is Debian's (``/usr/bin/chromium``, or ``--chromium``), driven with Playwright's sync
API (the ``dev`` extra); WebGL runs on SwiftShader, as in the browser tests.
"""

from __future__ import annotations

import base64
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from server.errors import BenchError

CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--use-angle=swiftshader",
    "--disable-background-timer-throttling",
    "--disable-renderer-backgrounding",
]
DROP = """(files) => {
  const dt = new DataTransfer();
  for (const [name, b64] of files) {
    const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
    dt.items.add(new File([bytes], name));
  }
  const init = { dataTransfer: dt, bubbles: true, cancelable: true };
  document.getElementById('drop').dispatchEvent(new DragEvent('drop', init));
}"""
STATE = "window.__facecast && window.__facecast.state()"


def _wait(page: Any, js: str, timeout: float, what: str) -> float:
    """Seconds until ``js`` (with ``s`` the page state) is true; BenchError after ``timeout``."""
    started = time.perf_counter()
    try:
        page.wait_for_function(
            f"() => {{ const s = {STATE}; return !!(s && ({js})); }}",
            timeout=timeout * 1000,
            polling=50,
        )
    except Exception as exc:
        state = page.evaluate(STATE)
        own = state.get("own") if isinstance(state, dict) else None
        raise BenchError(f"the page did not get to {what} in {timeout:g} s: {own}") from exc
    return time.perf_counter() - started


def _far_point(page: Any, label: str) -> tuple[list[float], list[float], int]:
    """The marker of ``label`` on screen, and a free vertex ~40 px away to drag it to."""
    found: dict[str, Any] = page.evaluate(
        """(label) => {
          const f = window.__facecast;
          const p = f.points().find((q) => q.label === label);
          const taken = new Set(f.points().map((q) => q.vertex));
          const n = f.positions().length / 3;
          let best = -1, bestD = Infinity;
          for (let v = 0; v < n; v += 17) {
            if (taken.has(v)) continue;
            const [x, y] = f.screenOf(v);
            const d = Math.abs(Math.hypot(x - p.screen[0], y - p.screen[1]) - 40)
              + Math.abs(x - p.screen[0]);
            if (d < bestD) { bestD = d; best = v; }
          }
          return { start: p.screen, end: f.screenOf(best), vertex: best };
        }""",
        label,
    )
    return found["start"], found["end"], int(found["vertex"])


def run_page(
    chromium: Path,
    url: str,
    files: list[Path],
    admin_token: str,
    *,
    label: str = "4.1",
    timeout: float = 300.0,
    log: Callable[[str], None] = lambda _: None,
) -> dict[str, Any]:
    """Drop ``files`` on the page at ``url``, fix ``label``, save; seconds per step."""
    from playwright.sync_api import sync_playwright

    payload = [[f.name, base64.b64encode(f.read_bytes()).decode()] for f in files]
    steps: dict[str, float] = {}
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(chromium), args=CHROMIUM_ARGS)
        try:
            page = browser.new_context(viewport={"width": 960, "height": 640}).new_page()
            page.goto(url)
            _wait(page, "s.ready", 60, "the demo face")
            page.fill("#admin-token", admin_token)
            started = time.perf_counter()
            page.evaluate(DROP, payload)
            log("dropped; waiting for the server to tag the head")
            steps["upload_and_tag"] = _wait(
                page, "s.own.upload.state === 'ready'", timeout, "a tagged head"
            )
            steps["page_shows_it"] = _wait(
                page, "s.ready && s.pointsShown > 0 && s.mesh === s.own.upload.id", 120, "the head"
            )
            start, end, vertex = _far_point(page, label)
            log(f"dragging {label} to vertex {vertex}")
            t = time.perf_counter()
            page.mouse.move(*start)
            page.mouse.down()
            page.mouse.move(*end, steps=8)
            page.mouse.up()
            steps["drag"] = time.perf_counter() - t
            steps["heat_map_preview"] = _wait(
                page, f"s.own.preview && s.own.preview.label === '{label}'", 120, "the preview"
            )
            page.click("#save-fdp")
            steps["save_and_rebuild"] = _wait(
                page, "s.own.saving.state === 'ready' && s.ready && s.pointsShown > 0", 120, "save"
            )
            total = time.perf_counter() - started
            state = page.evaluate(STATE)
        finally:
            browser.close()
    if state["own"]["edits"]:
        raise BenchError(f"the saved face still shows unsaved edits: {state['own']['edits']}")
    return {
        "seconds": round(total, 2),
        "steps": {k: round(v, 2) for k, v in steps.items()},
        "moved": {"label": label, "vertex": vertex},
        "texture": state["texture"],
        "points": state["pointsShown"],
    }
