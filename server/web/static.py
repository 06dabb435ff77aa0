"""The web page: ``/``, its modules and the few npm packages it loads, all revalidated on every
load."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import FastAPI, Response
from fastapi.responses import FileResponse, HTMLResponse
from starlette.staticfiles import StaticFiles

WEB_PACKAGES = ("three", "@msgpack/msgpack", "@mediapipe/face_mesh")
"""The only node_modules packages the page may load from this server."""


def default_web_dir() -> Path:
    """``client/web`` of the checkout this server runs from."""
    return Path(__file__).resolve().parents[2] / "client" / "web"


class RevalidatedStaticFiles(StaticFiles):
    """Static files the browser must revalidate on every load (``Cache-Control: no-cache``).

    Without a Cache-Control header browsers cache by heuristic (a fraction of the file's age
    since Last-Modified), so after an upgrade a page could run an old module against a newer
    server: e.g. a compact viewer that does not fold visemes in. Revalidation costs a 304 per
    module, by ETag, and the page is a handful of modules.
    """

    def file_response(self, *args: Any, **kwargs: Any) -> Response:
        response = super().file_response(*args, **kwargs)
        response.headers["Cache-Control"] = "no-cache"
        return response


def mount_static(app: FastAPI, web: Path) -> None:
    index = web / "index.html"

    @app.api_route("/", methods=["GET", "HEAD"], include_in_schema=False, response_model=None)
    async def root() -> Response:
        if index.is_file():
            return FileResponse(index, headers={"Cache-Control": "no-cache"})
        return HTMLResponse(
            "<!doctype html><title>facecast</title><h1>facecast</h1>"
            "<p>The web page is not built here; the API is at <a href='/docs'>/docs</a>.</p>"
        )

    if (web / "src").is_dir():
        app.mount("/src", RevalidatedStaticFiles(directory=web / "src"), name="web-src")
    for package in WEB_PACKAGES:
        folder = web / "node_modules" / package
        if folder.is_dir():
            app.mount(
                f"/node_modules/{package}",
                RevalidatedStaticFiles(directory=folder),
                name=f"npm-{package}",
            )
