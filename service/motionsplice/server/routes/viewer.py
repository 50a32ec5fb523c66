"""The browser viewer at /viewer: static files only (page, script, icon, three.js from npm).

Not in the API schema. The folder is MOTIONSPLICE_VIEWER_DIR, else the repository's viewer/
(editable installs); three.js is the copy `npm ci` installs in its node_modules/.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse, RedirectResponse

from ..errors import ServiceError
from ..state import State

REPOSITORY_VIEWER = Path(__file__).resolve().parents[4] / "viewer"
# name in the URL -> media type; nothing else in the folder is served
PAGE_FILES = {"index.html": "text/html", "viewer.js": "text/javascript", "favicon.svg": "image/svg+xml"}

router = APIRouter(include_in_schema=False)


def viewer_root(state: State) -> Path:
    return (Path(state.settings.viewer_dir) if state.settings.viewer_dir else REPOSITORY_VIEWER).resolve()


def _not_found(name: str) -> ServiceError:
    return ServiceError("not_found", f"no viewer file {name!r}", status=404)


@router.get("/viewer")
async def viewer_redirect() -> RedirectResponse:
    # Relative URLs in the page (script, icon, vendor files, the API) need the trailing slash.
    return RedirectResponse("viewer/", status_code=307)


@router.get("/viewer/")
async def viewer_page(state: State) -> FileResponse:
    return await viewer_file("index.html", state)


@router.get("/viewer/{name}")
async def viewer_file(name: str, state: State) -> FileResponse:
    media = PAGE_FILES.get(name)
    path = viewer_root(state) / name
    if media is None or not path.is_file():
        raise _not_found(name)
    return FileResponse(path, media_type=media, headers={"Cache-Control": "no-cache"})


@router.get("/viewer/vendor/three/{path:path}")
async def three_file(path: str, state: State) -> FileResponse:
    """three.js as installed by `npm ci` in the viewer folder (the page imports it as modules)."""
    three = (viewer_root(state) / "node_modules" / "three").resolve()  # node_modules may be a link
    file = (three / path).resolve()
    if not file.is_relative_to(three) or not file.is_file():
        raise _not_found(path)
    return FileResponse(file)
