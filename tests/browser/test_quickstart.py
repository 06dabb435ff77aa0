"""The README's quick start, walked as a newcomer walks it: every command of a step runs as
printed (ports aside, see :mod:`tests.support.quickstart`), and real Chromium opens the address
the README names and sees the face it promises move."""

from __future__ import annotations

import json
import re
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import numpy as np
import pytest

from tests.support.browser import Browser, Page, launch
from tests.support.camera import FAKE_CAMERA
from tests.support.paths import ROOT
from tests.support.quickstart import SOURCE_TOKEN, Newcomer, Step, newcomer, quickstart_steps
from tests.support.takes import take_video

pytestmark = pytest.mark.browser

STEPS = quickstart_steps()
FRIEND = "friend.test"
"""A friend's address for the browser: mapped to 127.0.0.1, but not localhost to it."""


@pytest.fixture
def user(tmp_path: Path) -> Iterator[Newcomer]:
    work = tmp_path / "work"
    work.mkdir()
    with newcomer(work, tmp_path / "cache") as person:
        yield person


def _make_demo_is_ready() -> None:
    """``make demo`` would install first when the install is stale; the suite does not."""
    stale = subprocess.run(["make", "-q", "-C", str(ROOT), "install"], check=False).returncode
    if stale:
        pytest.skip("the install is not up to date: run `make install` first")


def _open(pages: Browser, user: Newcomer, step: Step, index: int = 0) -> Page:
    url = user.localise(step.urls[index])
    page = pages.open(url)
    page.wait_for("s.ready && s.lastFrame !== null", timeout=60)
    return page


def _positions(page: Page) -> np.ndarray:
    """The page's current (V, 3) float32 vertex positions, mesh units."""
    positions = page.page.evaluate("window.__facecast.positions()")
    return np.asarray(positions, dtype=np.float32).reshape(-1, 3)


def _travel(page: Page, seconds: float = 4.5) -> float:
    """The largest distance any vertex spans while the page is watched for ``seconds`` (mesh
    units): sampled every 0.25 s, so a looping take is seen through a whole loop."""
    looks = []
    for _ in range(int(seconds / 0.25)):
        looks.append(_positions(page))
        page.page.wait_for_timeout(250)
    stacked = np.stack(looks)
    return float(np.linalg.norm(stacked.max(axis=0) - stacked.min(axis=0), axis=1).max())


def test_the_quickstart_has_the_steps_a_newcomer_walks() -> None:
    titles = {n: s.title for n, s in STEPS.items()}
    assert sorted(titles) == [1, 2, 3, 4, 5], titles
    for step in STEPS.values():
        assert step.commands, f"step {step.number} ({step.title}) has no command"
    for number in (2, 3, 4):
        assert STEPS[number].urls, f"step {number} names no address to open"
    for command in (c for s in STEPS.values() for c in s.commands):
        for word in command.split():
            if word.startswith("docs/"):
                assert (ROOT / word).is_file(), f"the README uses {word}, which does not ship"


@pytest.mark.timeout(240)
def test_step_1_the_demo_animates_at_the_printed_address(user: Newcomer, pages: Browser) -> None:
    _make_demo_is_ready()
    step = STEPS[1]
    assert step.commands[0] == "make demo"
    job = user.serve(step.commands[0])
    assert job.url == user.localise("http://127.0.0.1:8765/?session=demo")
    assert user.localise("http://127.0.0.1:8765/?session=demo") in user.localise(step.text)
    page = pages.open(job.url)
    page.wait_for("s.ready && s.lastFrame !== null", timeout=60)
    assert page.state()["session"] == "demo"
    assert _travel(page) > 1.0  # cm: the demo opens the jaw and raises the brows (~3.7 cm here)
    page.assert_clean()


@pytest.mark.timeout(240)
def test_step_2_greta_plays_joy(user: Newcomer, pages: Browser) -> None:
    step = STEPS[2]
    serve, replay = step.commands
    user.serve(serve)
    user.start(replay)
    page = _open(pages, user, step)
    state = page.state()
    assert state["mesh"] == "greta_head"
    assert state["session"] == "joy"
    assert state["info"]["vertices"] == 4631
    assert _travel(page) > 1.0  # Greta is ~100 units tall; joy opens her jaw (~3.8 here)
    page.assert_clean()


@pytest.mark.timeout(420)
def test_step_3_a_video_drives_the_demo_face(user: Newcomer, pages: Browser) -> None:
    _make_demo_is_ready()
    step = STEPS[3]
    fetch, track, replay = step.commands
    take_video("sample_video_2")  # skips, saying why, when the registry is out of reach
    assert "sample_video_2" in user.run(fetch, timeout=300)
    user.run(track, timeout=300)
    written = (user.workdir / "smile.fap").read_text(encoding="utf-8").splitlines()
    assert len(written) > 2 * 300  # a mask and a value line per frame: 12 s at 30 fps
    user.serve(STEPS[1].commands[0])
    user.start(replay)
    page = _open(pages, user, step)
    assert page.state()["session"] == "smile"
    assert _travel(page) > 0.5  # cm: the man's smile and head turns (~2 cm here); still is 0
    page.assert_clean()


@pytest.mark.timeout(300)
def test_step_4_an_untagged_head_is_tagged_and_moves(user: Newcomer, pages: Browser) -> None:
    step = STEPS[4]
    tag, serve = step.commands
    said = user.run(tag, timeout=180)
    tagged = re.search(r"myhead\.fdp\.json: (\d+) feature points", said)
    assert tagged, said
    written = json.loads((user.workdir / "myhead.fdp.json").read_text(encoding="utf-8"))
    assert written["format"] == "facecast-fdp/1"
    # the count said is of points on vertices; the file also keeps off-mesh pupils
    assert len(written["points"]) >= int(tagged.group(1)) >= 50
    job = user.serve(serve)
    assert job.url == user.localise(step.urls[0])  # the address the README says serve prints
    page = _open(pages, user, step)
    assert page.state()["mesh"] == "greta_head"
    page.page.evaluate("window.__facecast.takeControl()")
    page.wait_for("s.source && s.source.ready", timeout=30)
    before = _positions(page)
    page.page.evaluate("window.__facecast.setFap(3, 400)")  # open the jaw
    page.page.wait_for_timeout(1500)
    after = _positions(page)
    assert float(np.abs(after - before).max()) > 0.5
    page.assert_clean()


@pytest.mark.timeout(300)
def test_step_5_a_friend_watches_and_performs_over_https(
    user: Newcomer, playwright: Any, chromium: Path
) -> None:
    step = STEPS[5]
    secret, serve = step.commands
    user.define(secret)
    user.env["FACECAST_ALLOWED_HOSTS"] = f"{FRIEND},127.0.0.1,localhost"
    job = user.serve(serve)
    assert job.url is not None
    assert job.url.startswith("https://127.0.0.1:")
    said = user.wait_said(job, "self-signed.crt")  # printed after the address
    assert "not private" in said  # the certificate's warning, said before friends meet it
    port = urlsplit(job.url).port
    friend = launch(
        playwright, chromium, [*FAKE_CAMERA, f"--host-resolver-rules=MAP {FRIEND} 127.0.0.1"]
    )
    try:
        address = f"https://{FRIEND}:{port}/?session=demo"
        watcher = friend.open(address, ignore_https_errors=True)
        watcher.wait_for("s.ready && s.lastFrame !== null", timeout=60)
        assert _travel(watcher, 3.0) > 1.0  # the demo plays for the friend
        performer = friend.open(
            f"{address}&token={SOURCE_TOKEN}", permissions=["camera"], ignore_https_errors=True
        )
        performer.wait_for("s.source && s.source.ready && s.capture !== null", timeout=60)
        assert performer.page.evaluate("window.isSecureContext") is True
        assert performer.state()["capture"]["state"] == "off"  # the camera is allowed
        before = _positions(watcher)
        performer.page.evaluate("window.__facecast.setFap(3, 600)")  # the friend opens the jaw
        watcher.page.wait_for_timeout(1500)
        assert _travel(watcher, 1.5) < 0.05  # the demo is paused for everyone: held still
        opened = _positions(watcher)
        assert float(np.abs(opened - before).max()) > 0.5  # the watcher saw the jaw move
        performer.assert_clean()
        watcher.assert_clean()
    finally:
        friend.close_pages()
        friend.browser.close()
