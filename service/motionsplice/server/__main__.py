"""`python -m motionsplice.server [--host] [--port] [--data PATH ...] [--workers N]` (= `motionsplice serve`)."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import socket
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from .logging import configure_logging
from .settings import Settings


def add_serve_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=8000, help="TCP port (default 8000)")
    parser.add_argument(
        "--data",
        nargs="+",
        metavar="PATH",
        help="database .toml manifest or .npz archive (default: MOTIONSPLICE_DATA, else built-in)",
    )
    parser.add_argument("--workers", type=int, default=1, help="uvicorn worker processes (default 1)")


def serve(
    host: str = "127.0.0.1", port: int = 8000, data: Sequence[str] | None = None, workers: int = 1, app=None
) -> None:
    """Run the service under uvicorn until interrupted (`app`: an app object instead, 1 worker)."""
    import uvicorn

    if data:
        # Through the environment, so every worker process reads the same settings.
        os.environ["MOTIONSPLICE_DATA"] = json.dumps([str(p) for p in data])
    if workers > 1:
        os.environ["MOTIONSPLICE_LOAD_IN_BACKGROUND"] = "false"
    settings = Settings()
    configure_logging(settings.log_level, settings.log_json)
    config = uvicorn.Config(
        app if app is not None else "motionsplice.server.app:create_app_from_env",
        factory=app is None,
        host=host,
        port=port,
        workers=workers,
        log_config=None,
        access_log=False,
        # Above the app's own limit, so the app can answer oversize messages with a reason first.
        ws_max_size=4 * settings.max_ws_message_bytes,
        ws_per_message_deflate=settings.ws_compression,
        timeout_graceful_shutdown=5,
    )
    sock = config.bind_socket()
    if settings.socket_send_buffer_bytes:
        # Accepted connections inherit the listener's buffer size (Linux, BSD, macOS).
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, settings.socket_send_buffer_bytes)
    if workers > 1:
        from uvicorn.supervisors import Multiprocess

        with _metrics_dir():
            Multiprocess(config, sockets=[sock]).run()
        return
    server = uvicorn.Server(config)
    # One process needs no shared folder, but one named by the deployment must exist and be clean.
    with _metrics_dir() if os.environ.get("PROMETHEUS_MULTIPROC_DIR") else contextlib.nullcontext():
        server.run(sockets=[sock])
    if not server.started:
        sys.exit(3)  # uvicorn's startup-failure code


@contextlib.contextmanager
def _metrics_dir():
    """A clean PROMETHEUS_MULTIPROC_DIR for the workers (inherited through the environment).

    A given folder is emptied first (stale files from an earlier run would be summed in);
    without one, a temporary folder is made and removed afterwards.
    """
    given = os.environ.get("PROMETHEUS_MULTIPROC_DIR")
    if given:
        folder = Path(given)
        folder.mkdir(parents=True, exist_ok=True)
        for stale in folder.glob("*.db"):
            stale.unlink()
        yield folder
        return
    with tempfile.TemporaryDirectory(prefix="motionsplice-metrics-") as tmp:
        os.environ["PROMETHEUS_MULTIPROC_DIR"] = tmp
        try:
            yield Path(tmp)
        finally:
            os.environ.pop("PROMETHEUS_MULTIPROC_DIR", None)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m motionsplice.server", description=__doc__)
    add_serve_arguments(parser)
    args = parser.parse_args(argv)
    serve(args.host, args.port, args.data, args.workers)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
