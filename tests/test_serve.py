"""`motionsplice serve` and `make run` as a user runs them: host/port from flags, environment or
make variables; a port in use, a database that fails to load and a closed pipe each end with one
clear line (or none) and an exit code that says what happened, never a traceback. Subprocesses."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from conftest_server import free_port

REPO = Path(__file__).resolve().parents[1]
MOTIONSPLICE = str(Path(sys.executable).with_name("motionsplice"))
BIN_MOTIONSPLICE = ".venv/bin/motionsplice"  # as the Makefile names it
# The stamps `make run` depends on count as up to date: the test must not reinstall anything.
MAKE_RUN = ["make", "-s", "-o", ".venv/.installed", "-o", "viewer/node_modules/.installed", "run"]


def _env(**settings: str) -> dict[str, str]:
    # A shell as a user has it: no MOTIONSPLICE_* settings, and no make variables from the
    # `make test` that may be running this suite (they turn `make run` into a sub-make).
    env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith("MOTIONSPLICE_") and k not in {"MAKELEVEL", "MAKEFLAGS", "MFLAGS", "MAKEOVERRIDES"}
    }
    env.update({f"MOTIONSPLICE_{k.upper()}": v for k, v in settings.items()})
    return env


@contextlib.contextmanager
def occupied_port():
    """A port some other program is listening on."""
    with socket.socket() as other:
        other.bind(("127.0.0.1", 0))
        other.listen()
        yield other.getsockname()[1]


@contextlib.contextmanager
def serving(cmd: list[str], env: dict[str, str]):
    process = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        yield process
    finally:
        process.send_signal(signal.SIGINT)
        try:
            _, stderr = process.communicate(timeout=15)  # reads and closes stderr
        except subprocess.TimeoutExpired:
            process.kill()
            _, stderr = process.communicate()
        process.stderr_text = stderr.decode(errors="replace")


def healthy(port: int, process: subprocess.Popen, timeout_s: float = 60) -> bool:
    """Whether /healthz answers on the port (it does at once, while the database loads)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and process.poll() is None:
        with contextlib.suppress(httpx.HTTPError):
            return httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1).status_code == 200
        time.sleep(0.1)
    return False


def error_lines(stderr: str) -> list[str]:
    """stderr without the JSON log lines: what a person reads."""
    return [line for line in stderr.splitlines() if line.strip() and not line.startswith("{")]


# -- host and port ----------------------------------------------------------------------------------
def test_serve_takes_host_and_port_from_the_environment_and_flags_win():
    env_port, flag_port = free_port(), free_port()
    with serving([MOTIONSPLICE, "serve"], _env(host="127.0.0.1", port=str(env_port))) as process:
        assert healthy(env_port, process)
    with (
        occupied_port() as busy,
        serving([MOTIONSPLICE, "serve", "--port", str(flag_port)], _env(port=str(busy))) as process,
    ):
        assert healthy(flag_port, process)


def test_a_port_in_use_is_one_line_naming_it_and_how_to_choose_another():
    with occupied_port() as port:
        proc = subprocess.run(
            [MOTIONSPLICE, "serve", "--port", str(port)],
            cwd=REPO,
            env=_env(),
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert proc.returncode == 1
    lines = error_lines(proc.stderr)
    assert len(lines) == 1, proc.stderr
    assert f"port {port} on 127.0.0.1 is already in use" in lines[0]
    assert f"--port {port + 1}" in lines[0] and f"make run PORT={port + 1}" in lines[0]
    assert "Traceback" not in proc.stderr


@pytest.mark.skipif(shutil.which("make") is None, reason="make not installed")
def test_make_run_passes_port_and_host_through():
    dry = subprocess.run(["make", "-n", "run", "PORT=8123", "HOST=0.0.0.0"], cwd=REPO, capture_output=True, text=True)
    assert "motionsplice serve --host 0.0.0.0 --port 8123" in dry.stdout, dry.stdout
    default = subprocess.run(["make", "-n", "run"], cwd=REPO, env=_env(), capture_output=True, text=True)
    assert "motionsplice serve --host 127.0.0.1 --port 8000" in default.stdout, default.stdout
    with occupied_port() as port:  # and for real: the same one line, through make
        proc = subprocess.run(
            [*MAKE_RUN, f"PORT={port}", "HOST=127.0.0.1"],
            cwd=REPO,
            env=_env(),
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert proc.returncode != 0
    assert f"port {port} on 127.0.0.1 is already in use" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.skipif(shutil.which("make") is None, reason="make not installed")
@pytest.mark.parametrize("case", ["port in use", "database fails to load"])
def test_make_run_fails_with_serves_one_line(tmp_path, case):
    # Plain `make` as a user types it (no -s): serve's one line, then make's own usual trailer
    # (`make: *** [Makefile:NN: run] Error N`, exit 2), nothing else.
    make_run = [arg for arg in MAKE_RUN if arg != "-s"]
    (tmp_path / "broken.toml").write_text("name = [\n")
    with occupied_port() as busy:
        settings = {"port in use": ({}, busy), "database fails to load": ({"data": str(tmp_path / "broken.toml")}, 0)}
        env, port = settings[case]
        proc = subprocess.run(
            [*make_run, f"PORT={port}"], cwd=REPO, env=_env(**env), capture_output=True, text=True, timeout=120
        )
    assert proc.returncode == 2  # make's status for a failed recipe
    lines = [line for line in error_lines(proc.stderr) if not line.startswith("make: *** [")]
    assert len(lines) == 1 and lines[0].startswith("motionsplice serve: error: "), proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stdout.strip() == f"{BIN_MOTIONSPLICE} serve --host 127.0.0.1 --port {port}"  # what make ran


def test_ctrl_c_ends_serve_normally():
    port = free_port()
    process = subprocess.Popen(
        [MOTIONSPLICE, "serve", "--port", str(port)],
        cwd=REPO,
        env=_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert healthy(port, process)
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert process.returncode == 0, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr


# -- a database that does not load --------------------------------------------------------------------
def _broken_databases(folder: Path) -> dict[str, tuple[Path, str]]:
    (folder / "broken.toml").write_text("name = [\n")
    (folder / "bad.npz").write_bytes(b"not an archive")
    (folder / "no_clip.toml").write_text('name = "mine"\n[[locomotion]]\nid = "walk"\nfile = "absent.bvh"\n')
    return {
        "broken manifest": (folder / "broken.toml", "not valid TOML"),
        "missing file": (folder / "missing.toml", "not found"),
        "bad archive": (folder / "bad.npz", "cannot read database archive"),
        "missing clip": (folder / "no_clip.toml", "absent.bvh"),
    }


@pytest.mark.parametrize("case", ["broken manifest", "missing file", "bad archive", "missing clip"])
def test_a_database_that_fails_to_load_exits_3_with_one_line(tmp_path, case):
    path, problem = _broken_databases(tmp_path)[case]
    cmd = [MOTIONSPLICE, "serve", "--port", str(free_port()), "--data", str(path)]
    proc = subprocess.run(cmd, cwd=REPO, env=_env(), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 3, proc.stderr
    lines = error_lines(proc.stderr)
    assert len(lines) == 1 and lines[0].startswith("motionsplice serve: error: database failed to load: "), proc.stderr
    assert path.name in lines[0] and problem in lines[0], lines[0]
    assert "Traceback" not in proc.stderr and "Terminated" not in proc.stderr


# -- broken pipes -----------------------------------------------------------------------------------
def test_a_reader_that_goes_away_ends_info_quietly():
    # The reader closes its end before the first line: every write meets a broken pipe.
    process = subprocess.Popen([MOTIONSPLICE, "info", "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    process.stdout.close()
    _, stderr = process.communicate(timeout=120)
    assert stderr == b"", stderr.decode()
    assert process.returncode == 141  # 128 + SIGPIPE, as a shell reports `cat big | head`
    # The README's way of meeting it.
    shell = subprocess.run(
        f"{MOTIONSPLICE} info --json | head -1", shell=True, capture_output=True, text=True, timeout=120
    )
    assert shell.stdout == "{\n" and shell.stderr == ""


# -- a baked archive ---------------------------------------------------------------------------------
def test_serve_on_a_baked_archive_reuses_its_precomputation(tmp_path):
    """`motionsplice bake` stores the splicer's precomputation beside the database; a server of the
    same code starting on the archive says it reused it, and serves."""
    import json

    archive = tmp_path / "builtin.npz"
    bake = subprocess.run([MOTIONSPLICE, "bake", str(archive)], capture_output=True, text=True, timeout=300)
    assert bake.returncode == 0, bake.stderr
    port = free_port()
    cmd = [MOTIONSPLICE, "serve", "--host", "127.0.0.1", "--port", str(port), "--data", str(archive)]
    with serving(cmd, _env(log_level="info")) as process:
        assert healthy(port, process)
        deadline = time.monotonic() + 120
        while httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=5).status_code != 200:
            assert time.monotonic() < deadline and process.poll() is None
            time.sleep(0.1)
        reply = httpx.post(f"http://127.0.0.1:{port}/v1/splices", json={"locomotion": "walk", "duration_s": 1.0})
        assert reply.status_code == 200, reply.text
    ready = [json.loads(line) for line in process.stderr_text.splitlines() if '"msg": "ready"' in line]
    assert ready and ready[0]["reused_precomputation"] is True, ready
