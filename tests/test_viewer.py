"""The viewer page in a real headless Chromium (Debian's), driven by Playwright, against a live server."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import httpx
import numpy as np
import pytest

playwright_sync = pytest.importorskip("playwright.sync_api")

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--use-angle=swiftshader",  # software WebGL: no GPU here
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",  # the machine has no network: don't try
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).exists():
        if os.environ.get("CI"):
            pytest.fail("Debian chromium is required for the viewer tests (make test installs it)")
        pytest.skip("chromium not installed (make test installs it)")
    with playwright_sync.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser):
    context = browser.new_context(viewport={"width": 1100, "height": 700})
    pg = context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    # A file the page asks for and does not get (e.g. a 404 favicon) is an error too. API answers
    # (/v1/...) are the page's own business: e.g. a 422 for the hull of an action that has none.
    pg.on("requestfailed", lambda r: errors.append(f"request failed: {r.url} ({r.failure})"))
    pg.on("response", lambda r: r.status >= 400 and "/v1/" not in r.url and errors.append(f"HTTP {r.status}: {r.url}"))
    pg.errors = errors
    yield pg
    context.close()


def _canvas_pixels(page) -> np.ndarray:
    from io import BytesIO

    from matplotlib.image import imread

    png = page.locator("#stage canvas").screenshot()
    return imread(BytesIO(png), format="png")[..., :3]


def test_viewer_streams_draws_and_follows_a_dragged_target(live_server, page, tmp_path):
    page.goto(f"{live_server.base_url}/viewer?autostart=0")
    page.wait_for_function("window.__viewer && window.__viewer.ready === true", timeout=30_000)
    # A walk with a left reach far enough ahead that there is time to drag before contact.
    page.fill("#duration", "12")
    page.select_option("#locomotion", "walk")
    page.select_option("#left-action", "reach")
    page.fill("#left-target", "0.5, 1.2, 9.0")
    page.select_option("#right-action", "")
    page.dispatch_event("#left-target", "change")
    page.wait_for_timeout(300)
    blank = _canvas_pixels(page)  # grid and target marker, no figure yet

    page.click("#start")
    page.wait_for_function("window.__viewer.state.framesReceived > 20", timeout=30_000)
    header = page.evaluate("window.__viewer.state.header")
    assert header["frame_count"] == 12 * 60 + 1 and len(header["skeleton"]["joints"]) == 31

    drawn = _canvas_pixels(page)
    changed = np.abs(drawn - blank).max(axis=-1) > 0.1
    # The figure (31 joints and bones) covers a visible patch of the canvas.
    assert changed.sum() > 300, f"only {changed.sum()} pixels changed"

    page.wait_for_function("window.__viewer.markerOnCanvas('left')", timeout=30_000)
    # With "camera follows" off the view holds still while the figure walks on, so the marker
    # is where it was seen however long the browser takes to press the button (on a loaded
    # machine the following camera moved it out from under the cursor: issue 9).
    page.uncheck("#follow")
    frames = page.evaluate("window.__viewer.state.framesReceived")
    start = page.evaluate("window.__viewer.markerScreenPosition('left')")
    page.wait_for_function(f"window.__viewer.state.framesReceived > {frames + 5}", timeout=10_000)
    still = page.evaluate("window.__viewer.markerScreenPosition('left')")
    # still to a fraction of a pixel (the camera's matrices are recomposed each frame); a
    # following camera moves it tens of pixels in those frames
    assert abs(still["x"] - start["x"]) < 0.5 and abs(still["y"] - start["y"]) < 0.5, (start, still)
    before = page.evaluate("window.__viewer.markerPosition('left')")
    page.mouse.move(start["x"], start["y"])
    page.mouse.down()
    # The camera holds still while a target is dragged, so a drag by a world distance is one
    # screen vector: 8 cm up from where the marker was grabbed, in steps.
    page.wait_for_function("window.__viewer.dragging()", timeout=5_000)
    lift_m = 0.08
    end = page.evaluate(f"window.__viewer.worldToScreen({before[0]}, {before[1] + lift_m}, {before[2]})")
    for k in range(1, 6):
        page.mouse.move(start["x"] + (end["x"] - start["x"]) * k / 5, start["y"] + (end["y"] - start["y"]) * k / 5)
        page.wait_for_timeout(30)
    page.mouse.up()
    page.check("#follow")  # the camera catches up with the character for the picture below
    after = page.evaluate("window.__viewer.markerPosition('left')")
    moved = np.subtract(after, before)
    # The marker moves in the plane facing the camera, so "8 cm up on screen" lands within a
    # few centimetres of 8 cm straight up, whatever the camera's distance.
    assert abs(np.linalg.norm(moved) - lift_m) < 0.03 and moved[1] > 0.05, f"the drag moved the marker by {moved}"
    page.wait_for_function("window.__viewer.state.acks.length >= 1", timeout=10_000)
    state = page.evaluate("window.__viewer.state")
    assert state["updatesSent"] >= 1
    assert state["acks"][-1]["hand"] == "left"

    # A picture of the moment of contact, kept with the test's temporary files (bench/viewer_picture.py
    # refreshes the README's picture on purpose).
    splice = httpx.post(f"{live_server.base_url}/v1/splices", json=page.evaluate("window.__viewer.state.request"))
    assert splice.status_code == 200, splice.text
    contact_s = splice.json()["report"]["hands"]["left"]["contact_time_s"]
    page.wait_for_function(f"window.__viewer.state.t >= {contact_s - 0.05}", timeout=30_000)
    page.screenshot(path=str(tmp_path / "viewer.png"))

    page.wait_for_function("window.__viewer.state.ended === true", timeout=30_000)
    report = page.evaluate("window.__viewer.state.lastReport")
    left = report["hands"]["left"]
    # The stream was re-spliced toward where the marker was dropped, and the hand got there.
    np.testing.assert_allclose(left["target"], after, atol=1e-6)
    assert left["reachable"]
    assert left["contact_error_m"] < 0.03
    assert not page.errors, page.errors


def test_viewer_shows_hulls_on_request(live_server, page):
    page.goto(f"{live_server.base_url}/viewer?autostart=0")
    page.wait_for_function("window.__viewer && window.__viewer.ready === true", timeout=30_000)
    page.click("#start")
    page.wait_for_function("window.__viewer.state.framesReceived > 5", timeout=30_000)
    without = _canvas_pixels(page)
    page.check("#show-hulls")
    page.wait_for_timeout(800)
    with_hulls = _canvas_pixels(page)
    assert (np.abs(with_hulls - without).max(axis=-1) > 0.1).sum() > 300
    assert not page.errors, page.errors


def test_viewer_page_gets_its_icon(live_server, page):
    icons = []
    page.on("response", lambda r: "favicon" in r.url and icons.append((r.status, r.headers.get("content-type"))))
    page.goto(f"{live_server.base_url}/viewer?autostart=0")
    page.wait_for_function("window.__viewer && window.__viewer.ready === true", timeout=30_000)
    page.wait_for_timeout(500)  # the browser asks for the icon after the page
    assert icons and icons[0][0] == 200 and icons[0][1].startswith("image/svg+xml"), icons
    assert not page.errors, page.errors


def test_viewer_redirects_and_serves_three_locally(live_server):
    r = httpx.get(f"{live_server.base_url}/viewer", follow_redirects=False)
    assert r.status_code == 307 and r.headers["location"].endswith("viewer/")
    js = httpx.get(f"{live_server.base_url}/viewer/vendor/three/build/three.module.js")
    assert js.status_code == 200 and "REVISION" in js.text
    assert httpx.get(f"{live_server.base_url}/viewer/..%2F..%2Fpyproject.toml").status_code == 404
