"""`python -m motionsplice.server [--host] [--port] [--data PATH] [--workers N]` (= `motionsplice serve`).

Host and port: the flags, else MOTIONSPLICE_HOST / MOTIONSPLICE_PORT, else 127.0.0.1:8000.
Exit codes: 0 after a normal shutdown; 1 when the port cannot be bound (one line saying which
and how to pick another); 3 when the database fails to load (one line naming the file and the
problem; the log has the details).
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import logging
import os
import socket
import sys
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

from .blas import pin_blas_threads
from .logging import configure_logging
from .settings import Settings

EXIT_BIND_FAILED = 1
EXIT_LOAD_FAILED = 3  # uvicorn's own code for a startup failure

log = logging.getLogger("motionsplice.server")


class ServeError(Exception):
    """The server could not run; the message is one line for the user, exit_code the process's."""

    def __init__(self, message: str, exit_code: int):
        super().__init__(message)
        self.exit_code = exit_code


def add_serve_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default=None, help="interface to bind (default: MOTIONSPLICE_HOST, else 127.0.0.1)")
    parser.add_argument("--port", type=int, default=None, help="TCP port (default: MOTIONSPLICE_PORT, else 8000)")
    parser.add_argument(
        "--data",
        default=None,
        metavar="PATH",
        help="database .toml manifest or .npz archive (default: MOTIONSPLICE_DATA, else built-in)",
    )
    parser.add_argument("--workers", type=int, default=1, help="uvicorn worker processes (default 1)")


def bind_listener(host: str, port: int) -> socket.socket:
    """The listening socket, or ServeError with one line saying what to do instead."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as e:
        sock.close()
        if e.errno == errno.EADDRINUSE:
            other = port + 1 if 0 < port < 65535 else 8001
            raise ServeError(
                f"port {port} on {host} is already in use (another server?); choose another port with "
                f"--port {other}, MOTIONSPLICE_PORT={other}, or make run PORT={other}",
                EXIT_BIND_FAILED,
            ) from None
        raise ServeError(f"cannot listen on {host}:{port}: {e.strerror or e}", EXIT_BIND_FAILED) from None
    return sock


def serve(
    host: str | None = None, port: int | None = None, data: str | None = None, workers: int = 1, app=None
) -> None:
    """Run the service under uvicorn until interrupted (`app`: an app object instead, 1 worker).

    Raises ServeError when the port cannot be bound or the database fails to load.
    """
    import uvicorn

    from .connections import CountedWebSocketProtocol, GuardedHttpProtocol

    if data:
        # Through the environment, so every worker process reads the same settings.
        os.environ["MOTIONSPLICE_DATA"] = str(data)
    if workers > 1:
        os.environ["MOTIONSPLICE_LOAD_IN_BACKGROUND"] = "false"
    settings = Settings()
    # workers inherit the pinned environment and start pinned (their numpy reads it at import)
    blas = pin_blas_threads(settings.blas_threads)
    host = settings.host if host is None else host
    port = settings.port if port is None else port
    configure_logging(settings.log_level, settings.log_json, secrets=(settings.api_key,))
    sock = bind_listener(host, port)
    if settings.socket_send_buffer_bytes:
        # Accepted connections inherit the listener's buffer size (Linux, BSD, macOS).
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, settings.socket_send_buffer_bytes)
    log.info("listening", extra={"url": f"http://{host}:{sock.getsockname()[1]}", "workers": workers, **blas})
    options = {
        "host": host,
        "port": port,
        "log_config": None,
        "access_log": False,
        # Above the app's own limit, so the app can answer oversize messages with a reason first.
        "ws_max_size": 4 * settings.max_ws_message_bytes,
        "ws_per_message_deflate": settings.ws_compression,
        "timeout_graceful_shutdown": settings.shutdown_grace_s,
        # X-Forwarded-For only from the proxies named (uvicorn trusts 127.0.0.1 by default: any local
        # client could pick its own rate-limit bucket with a made-up header).
        "proxy_headers": settings.forwarded_allow_ips is not None,
        "forwarded_allow_ips": settings.forwarded_allow_ips,
        # Past this many open connections uvicorn answers 503 at once: silent connections cannot
        # use up the process's file handles (each also needs one per splice file, log, socket).
        "limit_concurrency": settings.max_connections,
        # ... and per address, with a deadline for request headers (server/connections.py)
        "http": GuardedHttpProtocol,
        "ws": CountedWebSocketProtocol,
    }
    try:
        if workers > 1:
            _serve_workers(uvicorn, options, sock, workers)
        else:
            _serve_one(uvicorn, options, sock, settings, app)
    except KeyboardInterrupt:  # uvicorn re-raises Ctrl-C after its graceful shutdown: that is a normal end
        log.info("stopped")


def _serve_one(uvicorn, options: dict, sock: socket.socket, settings: Settings, app) -> None:
    from .app import create_app

    app = app if app is not None else create_app(settings)
    server = uvicorn.Server(uvicorn.Config(app, **options))
    state = app.state.service

    def stop() -> None:
        server.should_exit = True

    state.on_load_failed = stop
    # One process needs no shared folder, but one named by the deployment must exist and be clean.
    with _metrics_dir() if os.environ.get("PROMETHEUS_MULTIPROC_DIR") else contextlib.nullcontext():
        server.run(sockets=[sock])
    if state.load_error is not None and settings.exit_on_load_error:
        raise ServeError(f"database failed to load: {state.load_error}", EXIT_LOAD_FAILED)
    if not server.started:
        raise ServeError("the server did not start (see the log above)", EXIT_LOAD_FAILED)


def _serve_workers(uvicorn, options: dict, sock: socket.socket, workers: int) -> None:
    from uvicorn.supervisors import Multiprocess

    config = uvicorn.Config("motionsplice.server.app:create_app_from_env", factory=True, workers=workers, **options)
    supervisor = Multiprocess(config, sockets=[sock])
    with _metrics_dir():
        supervisor.run()
    if any(p.exitcode == EXIT_LOAD_FAILED for p in supervisor.processes):
        source = os.environ.get("MOTIONSPLICE_DATA") or "the built-in database"
        raise ServeError(
            f"a worker failed to start, usually because the database failed to load ({source}): "
            "see 'database load failed' in the log above",
            EXIT_LOAD_FAILED,
        )


@contextlib.contextmanager
def _metrics_dir() -> Iterator[Path]:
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
    parser = argparse.ArgumentParser(prog="python -m motionsplice.server", description=__doc__.splitlines()[0])
    add_serve_arguments(parser)
    args = parser.parse_args(argv)
    try:
        serve(args.host, args.port, args.data, args.workers)
    except ServeError as err:
        print(f"{parser.prog}: error: {err}", file=sys.stderr)
        return err.exit_code
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
