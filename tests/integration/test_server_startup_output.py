"""What ``facecast serve`` says when it starts: the URL of the face it serves, no URL for a
demo it does not run, ``fdp check`` errors of a face it loads, and no eyeball warning for the
demo face (which has no eyeballs by design)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx

from tests.support.meshes import closed_mouth_face


def printed(server: Any) -> list[str]:
    """The lines the server printed before its first log line (stdout: the URLs)."""
    start = next(i for i, line in enumerate(server.log) if line.startswith("facecast serving"))
    return [line for line in server.log[start:] if not line[:4].isdigit()]  # not log lines


def test_the_demo_starts_without_an_eyeball_warning(dev_server: Any) -> None:
    assert dev_server.url.endswith("/?session=demo")
    assert not [line for line in dev_server.log if "eyeball" in line]


def test_a_face_with_a_closed_mouth_is_warned_about_and_its_url_printed(
    spawn: Any, tmp_path: Path
) -> None:
    obj, fdp = closed_mouth_face(tmp_path)
    server = spawn("--mesh", str(obj), "--fdp", str(fdp))
    assert server.url.endswith("/?session=demo&mesh=canonical_face")
    warnings = [line for line in server.log if "fdp check error" in line]
    assert len(warnings) == 3, server.log  # mouth, left eye, right eye
    assert all(" WARNING " in line for line in warnings)
    assert server.logged(f"details: facecast fdp check {obj} {fdp}")
    # served all the same: the user may want to look at it
    with httpx.Client(base_url=server.base, trust_env=False) as client:
        assert client.get("/api/meshes/canonical_face").status_code == 200


def test_no_demo_prints_no_demo_url(spawn: Any, tmp_path: Path) -> None:
    server = spawn("--no-demo")
    assert server.url == f"{server.base}/"
    assert not [line for line in printed(server) if "demo" in line]
    with httpx.Client(base_url=server.base, trust_env=False) as client:
        detail = client.get("/api/meshes/demo").json()["detail"]
    assert "it has no faces" in detail
