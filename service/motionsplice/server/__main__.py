"""`python -m motionsplice.server [--host] [--port] [--data PATH ...] [--workers N]` (= `motionsplice serve`)."""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Sequence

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


def serve(host: str = "127.0.0.1", port: int = 8000, data: Sequence[str] | None = None, workers: int = 1) -> None:
    """Run the service under uvicorn until interrupted."""
    import uvicorn

    if data:
        # Through the environment, so every worker process reads the same settings.
        os.environ["MOTIONSPLICE_DATA"] = json.dumps([str(p) for p in data])
    settings = Settings()
    configure_logging(settings.log_level, settings.log_json)
    uvicorn.run(
        "motionsplice.server.app:create_app_from_env",
        factory=True,
        host=host,
        port=port,
        workers=workers,
        log_config=None,
        access_log=False,
        # Above the app's own limit, so the app can answer oversize messages with a reason first.
        ws_max_size=4 * settings.max_ws_message_bytes,
        timeout_graceful_shutdown=5,
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m motionsplice.server", description=__doc__)
    add_serve_arguments(parser)
    args = parser.parse_args(argv)
    serve(args.host, args.port, args.data, args.workers)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
