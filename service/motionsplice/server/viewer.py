"""The browser viewer at /viewer: static files only (page, script, three.js from npm)."""

from __future__ import annotations

import os
from pathlib import Path

from fastapi import APIRouter, FastAPI, HTTPException
from fastapi.responses import FileResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles

PAGE_FILES = {"index.html": "index.html", "viewer.js": "viewer.js"}


def default_viewer_dir() -> Path:
    """`MOTIONSPLICE_VIEWER_DIR`, else the repository's viewer/ (editable installs)."""
    env = os.environ.get("MOTIONSPLICE_VIEWER_DIR")
    return Path(env) if env else Path(__file__).resolve().parents[3] / "viewer"


def mount_viewer(app: FastAPI, viewer_dir: Path | None = None) -> None:
    """Serve the viewer page and its vendored three.js (installed by `npm ci` in viewer/)."""
    root = (viewer_dir or default_viewer_dir()).resolve()
    three = root / "node_modules" / "three"
    router = APIRouter(include_in_schema=False)

    @router.get("/viewer")
    async def viewer_redirect() -> RedirectResponse:
        # Relative URLs in the page (script, vendor files, the API) need the trailing slash.
        return RedirectResponse("viewer/", status_code=307)

    @router.get("/viewer/")
    async def viewer_page() -> FileResponse:
        return await viewer_file("index.html")

    @router.get("/viewer/{name}")
    async def viewer_file(name: str) -> FileResponse:
        file = PAGE_FILES.get(name)
        if file is None or not (root / file).is_file():
            raise HTTPException(404, f"no viewer file {name!r}")
        media = "text/html" if file.endswith(".html") else "text/javascript"
        return FileResponse(root / file, media_type=media, headers={"Cache-Control": "no-cache"})

    app.include_router(router)
    if three.is_dir():
        app.mount("/viewer/vendor/three", StaticFiles(directory=three), name="viewer-three")
