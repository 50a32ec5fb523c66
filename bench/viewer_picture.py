"""The README's picture: the viewer at the moment a walking character's left hand meets its target.

    .venv/bin/python bench/viewer_picture.py [--target X Y Z] [--out bench/out/viewer.png]

Starts `motionsplice serve` (bench_server.Server), opens /viewer in Debian's Chromium through
Playwright (the launch arguments of tests/test_viewer.py), and streams a walk with a left-hand
reach. Playwright sits on the page's websocket: it reads the splice request from the page's
`start` message, asks the server for that splice's contact time (POST /v1/splices, the same
deterministic splice) and forwards the stream's frames up to the contact frame only, so the page
holds the pose at contact while the screenshot is taken; a realtime stream would have moved on by
the time the screenshot is done. Only this bench writes bench/out/viewer.png (the tests keep
their screenshots in temporary folders).
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import sys
import threading
import time
from pathlib import Path

import httpx

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
OUT = HERE / "out"

from bench_server import Server  # noqa: E402

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = [  # as tests/test_viewer.py: software WebGL, no network
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]
VIEWPORT = {"width": 1100, "height": 700}
DEFAULT_TARGET = (0.55, 1.3, 2.6)  # the README's left-hand reach
DURATION_S = 4.0


class HoldAtContact:
    """Websocket route: page <-> server, with the server's messages cut off after the contact frame."""

    def __init__(self, base_url: str) -> None:
        self.base_url = base_url
        self.contact_seq: int | None = None
        self.report: dict | None = None
        self.held = threading.Event()  # the contact frame went to the page; nothing after it will

    def __call__(self, ws) -> None:
        server = ws.connect_to_server()

        def from_page(message: str | bytes) -> None:
            msg = json.loads(message) if isinstance(message, str) else {}
            if msg.get("type") == "start":
                splice = httpx.post(f"{self.base_url}/v1/splices", json=msg["request"], timeout=120)
                splice.raise_for_status()
                self.report = splice.json()["report"]
                self.contact_seq = round(self.report["hands"]["left"]["contact_time_s"] * self.report["fps"])
            server.send(message)

        def from_server(message: str | bytes) -> None:
            if self.held.is_set():
                return
            ws.send(message)
            msg = json.loads(message) if isinstance(message, str) else {}
            if msg.get("type") == "frame" and msg["seq"] >= self.contact_seq:
                self.held.set()

        ws.on_message(from_page)
        server.on_message(from_server)


def take_picture(base_url: str, target: tuple[float, float, float], out: Path) -> dict:
    from playwright.sync_api import sync_playwright

    route = HoldAtContact(base_url)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        page = browser.new_context(viewport=VIEWPORT).new_page()
        page.route_web_socket(re.compile(r".*/v1/stream$"), route)
        page.goto(f"{base_url}/viewer/?autostart=0")
        page.wait_for_function("window.__viewer && window.__viewer.ready === true", timeout=60_000)
        page.fill("#duration", f"{DURATION_S:g}")
        page.select_option("#locomotion", "walk")
        page.select_option("#left-action", "reach")
        page.fill("#left-target", ", ".join(f"{v:g}" for v in target))
        page.select_option("#right-action", "")  # the right arm keeps the walk's swing
        page.set_checked("#loop", False)
        page.dispatch_event("#left-target", "change")
        page.click("#start")
        deadline = time.monotonic() + 60
        while not route.held.is_set():  # Playwright runs the route's callbacks while we wait here
            if time.monotonic() > deadline:
                raise RuntimeError("the stream did not reach the contact frame in 60 s")
            page.wait_for_timeout(50)
        page.wait_for_timeout(500)  # a few animation frames draw the held pose
        shown_t = page.evaluate("window.__viewer.state.t")
        out.parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(out))
        browser.close()
    left = route.report["hands"]["left"]
    return {
        "picture": str(out),
        "target": list(target),
        "contact_time_s": left["contact_time_s"],
        "shown_t_s": shown_t,
        "contact_error_m": left["contact_error_m"],
        "reachable": left["reachable"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--target", nargs=3, type=float, default=DEFAULT_TARGET, metavar=("X", "Y", "Z"))
    parser.add_argument("--out", type=Path, default=OUT / "viewer.png")
    args = parser.parse_args()
    server = Server()
    try:
        result = take_picture(server.url, tuple(args.target), args.out)
    finally:
        server.stop()
    print(
        f"{result['picture']}: left hand at t={result['shown_t_s']:.3f} s (contact {result['contact_time_s']:.3f} s), "
        f"{result['contact_error_m'] * 100:.2f} cm from the target {result['target']}"
    )


if __name__ == "__main__":
    main()
