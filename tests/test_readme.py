"""Every command and snippet in README.md runs as written (issue 9 item 2).

The fenced blocks are read from README.md when the tests are collected, never copied here:

- ```sh blocks: each command line (its `# comment` stripped) runs for real in a temporary
  folder that stands for the repository root: `.venv` there links to the checkout's, so
  `.venv/bin/motionsplice ...` is run exactly as written, and whatever a command writes
  (`-o out.bvh`, `bake builtin.npz`) lands in the temporary folder, never in the checkout.
  A `serve` command is started on a free port (`--port` appended: the README shows the
  default), waited for on /readyz, asked for one splice and stopped.
- the ```toml block is the manifest: written there as `my_manifest.toml`, with the clips it
  names, which this test writes from the built-in database (its walk cycle, its punches one
  after another) at the manifest's `scale`.
- the ```json block is POSTed to the live server.
- ```python blocks run as scripts against the live server. The one change: the README's
  `http://127.0.0.1:8000` becomes the live server's base URL.
- the Quick start: `make run` runs (on a free port, `PORT=`) and must serve; `make test` is
  what CI runs (`.ci/run`), so it is not run from inside the suite.

A command that no check below knows fails the test: a new README command needs a check here.
MOTIONSPLICE_TEST_README=<path> runs all of this on another README (a draft, or a copy broken
on purpose to see these tests fail).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest
from conftest_server import free_port
from motionsplice.core.bvh import load_bvh, save_bvh
from motionsplice.core.clip import Clip

REPO = Path(__file__).resolve().parents[1]
README = Path(os.environ.get("MOTIONSPLICE_TEST_README", REPO / "README.md"))
MANIFEST_NAME = "my_manifest.toml"  # what the README's commands call the manifest sample
README_URL = "http://127.0.0.1:8000"  # the README's server address, swapped for the live server's
CONTACT_TOL_M = 0.02
COMMAND_TIMEOUT_S = 240.0
READY_TIMEOUT_S = 120.0
# Each punch copied into the manifest's clip: its apex and this much on either side. Whole
# examples start and end with the arm hanging, which is as far from the shoulder as a punch
# and would count as an apex too; a boxer's repetitions go from guard to guard.
PUNCH_HALF_WINDOW_S = 0.4


@dataclass(frozen=True)
class Block:
    lang: str  # the fence's info string: "sh", "toml", "json", "python", "" (none)
    text: str
    line: int  # README line of the opening fence


def readme_blocks(path: Path = README) -> list[Block]:
    text = path.read_text()
    blocks = []
    for match in re.finditer(r"^```([\w-]*)[ \t]*\n(.*?)^```[ \t]*$", text, re.M | re.S):
        line = text.count("\n", 0, match.start()) + 1
        blocks.append(Block(match.group(1), match.group(2), line))
    return blocks


def blocks_of(lang: str) -> list[Block]:
    return [b for b in readme_blocks() if b.lang == lang]


def the_block(lang: str) -> Block:
    """The README's one block of `lang` (the manifest sample, the request)."""
    found = blocks_of(lang)
    assert len(found) == 1, f"expected one ```{lang} block in {README}, found {len(found)}"
    return found[0]


@dataclass(frozen=True)
class Command:
    argv: tuple[str, ...]
    line: int

    @property
    def text(self) -> str:
        return shlex.join(self.argv)


def commands(lang: str) -> list[Command]:
    """The command lines of the README's `lang` blocks, comments stripped, blank lines skipped."""
    found = []
    for block in blocks_of(lang):
        for offset, raw in enumerate(block.text.splitlines(), start=1):
            argv = shlex.split(raw, comments=True)
            if argv:
                found.append(Command(tuple(argv), block.line + offset))
    return found


def _id(command: Command) -> str:
    return f"L{command.line}:{command.text}"


def user_env() -> dict[str, str]:
    """A fresh shell's environment: none of this machine's MOTIONSPLICE_* settings."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MOTIONSPLICE_")}
    env["PYTHONUNBUFFERED"] = "1"
    return env


def run(
    argv: list[str] | tuple[str, ...], cwd: Path, timeout: float = COMMAND_TIMEOUT_S
) -> subprocess.CompletedProcess:
    return subprocess.run(list(argv), cwd=cwd, env=user_env(), capture_output=True, text=True, timeout=timeout)


# -- servers the README starts ----------------------------------------------------------------------
@contextlib.contextmanager
def serving(argv: list[str], cwd: Path, port: int, log: Path) -> Iterator[str]:
    """Start argv (a server on `port`) in its own process group, output to `log`; its base URL once
    /readyz says ready."""
    with log.open("wb") as out:
        process = subprocess.Popen(
            argv, cwd=cwd, env=user_env(), stdout=out, stderr=subprocess.STDOUT, start_new_session=True
        )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + READY_TIMEOUT_S
        while True:
            if process.poll() is not None:
                pytest.fail(f"{shlex.join(argv)} exited with {process.returncode}:\n{log.read_text()[-3000:]}")
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(url + "/readyz", timeout=1).status_code == 200:
                    break
            if time.monotonic() > deadline:
                pytest.fail(f"{shlex.join(argv)} not ready in {READY_TIMEOUT_S} s:\n{log.read_text()[-3000:]}")
            time.sleep(0.2)
        yield url
    finally:
        # The whole group: `make run` is make, a shell and the server.
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGINT)
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


def with_port(argv: tuple[str, ...], port: int) -> list[str]:
    """argv with `--port` set to port (replaced when given, appended otherwise)."""
    args = list(argv)
    if "--port" in args:
        args[args.index("--port") + 1] = str(port)
        return args
    return [*args, "--port", str(port)]


# -- the manifest sample and the clips it names ----------------------------------------------------------
@pytest.fixture(scope="module")
def builtin_db():
    from motionsplice.data.sources import load_database

    return load_database()


def _loop_clip(db, entry: dict) -> Clip:
    clip = db.locomotion_clip(entry["id"]).clip
    stop = entry.get("frames", [0, clip.num_frames])[1]
    # enough cycles for the file frames the entry asks for, at the database rate
    return clip.loop_to(stop / clip.fps + 0.5) if entry.get("loop") else clip


def _repetitions_clip(db, entry: dict) -> Clip:
    examples = db.action(entry["hand"], entry["id"]).examples
    half = round(PUNCH_HALF_WINDOW_S * db.fps)
    parts = [ex.clip.slice(max(0, ex.apex_frame - half), ex.apex_frame + half) for ex in examples]
    return Clip(
        parts[0].skeleton,
        np.concatenate([p.root_pos for p in parts]),
        np.concatenate([p.local_rot for p in parts]),
        parts[0].fps,
    )


@pytest.fixture(scope="module")
def workspace(tmp_path_factory, builtin_db) -> Path:
    """A folder that stands for the repository root: `.venv` linked, the manifest and its clips."""
    folder = tmp_path_factory.mktemp("readme")
    (folder / ".venv").symlink_to(REPO / ".venv")
    manifest_block = the_block("toml")
    (folder / MANIFEST_NAME).write_text(manifest_block.text)
    manifest = tomllib.loads(manifest_block.text)
    for kind, make_clip in (("locomotion", _loop_clip), ("actions", _repetitions_clip)):
        for entry in manifest.get(kind, []):
            scale = entry.get("scale", manifest.get("scale", 0.01))
            save_bvh(make_clip(builtin_db, entry), folder / entry["file"], scale=scale)
    return folder


# -- checks per README command -----------------------------------------------------------------------------
def check_info(command: Command, cwd: Path, db) -> None:
    proc = run(command.argv, cwd)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    source = command.argv[2] if len(command.argv) > 2 else "builtin"
    if source == MANIFEST_NAME:
        manifest = tomllib.loads((cwd / MANIFEST_NAME).read_text())
        assert lines[0].startswith(f"database {manifest['name']!r}"), proc.stdout
        for entry in manifest["locomotion"]:
            assert any(
                line.split()[:1] == [entry["id"]] and ("loop" in line) == entry.get("loop", False) for line in lines
            )
        for entry in manifest["actions"]:
            # one example per detected apex: every repetition the clip holds, and no more
            count = len(db.action(entry["hand"], entry["id"]).examples)
            hands = [entry["hand"]] + (["left" if entry["hand"] == "right" else "right"] if entry.get("mirror") else [])
            for hand in hands:
                wanted = [hand, entry["id"], entry["kind"], str(count), "examples"]
                assert any(line.split()[:5] == wanted for line in lines), (wanted, proc.stdout)
    else:
        assert lines[0].startswith(f"database {db.name!r}"), proc.stdout
        for lid in db.locomotion:
            assert any(line.split()[:1] == [lid] for line in lines), (lid, proc.stdout)
        for hand, actions in db.actions.items():
            for aid, action in actions.items():
                assert any(line.split()[:4] == [hand, aid, action.kind, str(len(action.examples))] for line in lines)


def _check_splice_output(command: Command, cwd: Path, proc: subprocess.CompletedProcess) -> dict:
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    for hand, info in report["hands"].items():
        if info["target"] is not None:
            assert info["contact_error_m"] < CONTACT_TOL_M, (hand, info)
    args = list(command.argv)
    output = next((args[i + 1] for i, a in enumerate(args) if a in ("-o", "--output")), None)
    if output is not None:
        units = args[args.index("--units") + 1] if "--units" in args else "m"
        clip = load_bvh(cwd / output, scale=1.0 if units == "m" else 0.01)
        assert clip.num_frames == report["frame_count"] and clip.fps == pytest.approx(report["fps"])
        assert clip.skeleton.height() == pytest.approx(report["height_m"], abs=1e-3)
    return report


def check_splice(command: Command, cwd: Path, db) -> None:
    _check_splice_output(command, cwd, run(command.argv, cwd))


def check_bake(command: Command, cwd: Path, db) -> None:
    from motionsplice.data.sources import load_database

    proc = run(command.argv, cwd)
    assert proc.returncode == 0, proc.stderr
    archive = load_database(cwd / command.argv[2])
    assert archive.summary() == db.summary()


def _one_splice(url: str) -> None:
    """A splice on whatever the server serves: its first locomotion, a gesture per hand (a reach
    would need a target inside its hull)."""
    clips = httpx.get(url + "/v1/clips", timeout=30).json()
    request: dict = {"locomotion": clips["locomotion"][0]["id"], "duration_s": 2.0}
    for action in clips["actions"]:
        if action["kind"] != "reach":
            request.setdefault(action["hand"], {"action": action["id"]})
    r = httpx.post(url + "/v1/splices", json=request, timeout=120)
    assert r.status_code == 200, r.text
    assert r.json()["report"]["frame_count"] == 121


def check_serve(command: Command, cwd: Path, db) -> None:
    port = free_port()
    with serving(with_port(command.argv, port), cwd, port, cwd / f"server-{port}.log") as url:
        if "--data" in command.argv:
            manifest = tomllib.loads((cwd / command.argv[command.argv.index("--data") + 1]).read_text())
            assert httpx.get(url + "/v1/clips").json()["database"] == manifest["name"]
        _one_splice(url)


CHECKS = {"info": check_info, "splice": check_splice, "bake": check_bake, "serve": check_serve}


@pytest.mark.parametrize("command", commands("sh"), ids=_id)
def test_readme_shell_command_runs(command: Command, workspace: Path, builtin_db) -> None:
    assert Path(command.argv[0]).name == "motionsplice", f"README line {command.line}: no check for {command.text}"
    check = CHECKS.get(command.argv[1])
    assert check is not None, f"README line {command.line}: no check for `motionsplice {command.argv[1]}`"
    check(command, workspace, builtin_db)


def test_the_readme_manifest_sample_is_a_database_to_splice_on(workspace: Path) -> None:
    """`splice --data my_manifest.toml`: the sample's options arrive in the splice."""
    manifest = tomllib.loads((workspace / MANIFEST_NAME).read_text())
    (punch,) = (e for e in manifest["actions"] if e["kind"] == "punch")
    argv = (
        ".venv/bin/motionsplice",
        "splice",
        "--data",
        MANIFEST_NAME,
        "--locomotion",
        manifest["locomotion"][0]["id"],
    )
    argv += ("--duration", "3", f"--{punch['hand']}", punch["id"], "-o", "manifest_punch.bvh")
    command = Command(argv, 0)
    report = _check_splice_output(command, workspace, run(argv, workspace))
    info = report["hands"][punch["hand"]]
    assert info["tempo"]["range"] == punch["tempo_range"] and info["effector"]["kind"] == punch["effector"]


def test_every_readme_block_is_one_these_tests_run() -> None:
    sh = commands("sh")
    # what the README shows at least: its database, its manifest, a splice written to BVH, a server, a bake
    assert {c.argv[1] for c in sh} >= set(CHECKS), [c.text for c in sh]
    assert any(MANIFEST_NAME in c.argv for c in sh)
    known = {"sh", "toml", "json", "python", ""}
    assert {b.lang for b in readme_blocks()} <= known, [(b.lang, b.line) for b in readme_blocks()]


# -- the request and the client ---------------------------------------------------------------------------
def test_readme_json_request_is_spliced(live_server) -> None:
    block = the_block("json")
    request = json.loads(block.text)
    r = httpx.post(live_server.base_url + "/v1/splices", json=request, timeout=120)
    assert r.status_code == 200, r.text
    hands = r.json()["report"]["hands"]
    targeted = [hand for hand in ("left", "right") if (request.get(hand) or {}).get("target") is not None]
    assert targeted
    for hand in targeted:
        assert hands[hand]["reachable"] and hands[hand]["contact_error_m"] < CONTACT_TOL_M, hands[hand]


# The snippet runs as a file; afterwards this prints what it left behind (its `frames`), so the
# test sees the stream's result without adding a line to the snippet.
_RUN_SNIPPET = """
import json, runpy, sys
names = runpy.run_path(sys.argv[1], run_name="__main__")
frames = names.get("frames")
print(json.dumps({"seqs": None if frames is None else [f.seq for f in frames],
                  "joints": None if not frames else len(frames[0].local_rot)}))
"""


@pytest.mark.parametrize("index", range(len(blocks_of("python"))))
def test_readme_python_snippet_runs(index: int, live_server, tmp_path: Path) -> None:
    block = blocks_of("python")[index]
    if "http://" in block.text:  # talks to a server: the README's, which the substitution finds
        assert README_URL in block.text, f"README line {block.line}: a server address other than {README_URL}"
    script = tmp_path / "snippet.py"
    script.write_text(block.text.replace(README_URL, live_server.base_url))
    proc = run([sys.executable, "-c", _RUN_SNIPPET, str(script)], tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr
    *printed, left_behind = proc.stdout.splitlines()
    # what the snippet prints: the left hand's contact error, metres
    assert printed and all(0 <= float(value) < CONTACT_TOL_M for value in printed), printed
    facts = json.loads(left_behind)
    if facts["seqs"] is not None:  # the stream: every frame of the 4 s splice, in order
        assert facts["seqs"] == list(range(4 * 60 + 1)) and facts["joints"] == 31, facts


# -- the quick start ---------------------------------------------------------------------------------------
def quick_start() -> list[Command]:
    """The Quick start's commands: the README's fenced block without a language."""
    return commands("")


def quick_start_command(*prefix: str) -> Command:
    found = [c for c in quick_start() if c.argv[: len(prefix)] == prefix]
    assert len(found) == 1, f"the Quick start has no single `{shlex.join(prefix)}`: {[c.text for c in quick_start()]}"
    return found[0]


def test_quick_start_is_make_run_and_make_test() -> None:
    # the two commands the tests below check, and nothing they do not
    assert [c.text for c in quick_start()] == ["make run", "make test"], "a Quick start command without a check"


def test_quick_start_make_run_serves(tmp_path: Path) -> None:
    make_run = quick_start_command("make", "run")
    port = free_port()
    with serving([*make_run.argv, f"PORT={port}"], REPO, port, tmp_path / "make-run.log") as url:
        assert httpx.get(url + "/viewer/", timeout=10).status_code == 200  # "open .../viewer"
        _one_splice(url)


def test_quick_start_make_test_is_what_ci_runs() -> None:
    # `make test` runs this suite: CI's entry point calls it instead of the suite recursing.
    make_test = quick_start_command("make", "test")
    ci = [shlex.split(line, comments=True) for line in (REPO / ".ci" / "run").read_text().splitlines()]
    assert list(make_test.argv) in ci
    assert re.search(r"^test:", (REPO / "Makefile").read_text(), re.M)


# -- the CMU manifest the README points to -------------------------------------------------------------------
def test_the_cmu_manifest_splices_with_a_clamped_target(cmu_dir: Path, tmp_path: Path) -> None:
    """README: `tests/data/cmu_manifest.toml` is a complete example on real CMU capture."""
    assert "tests/data/cmu_manifest.toml" in README.read_text()
    argv = [
        str(REPO / ".venv" / "bin" / "motionsplice"),
        "splice",
        "--data",
        str(REPO / "tests/data/cmu_manifest.toml"),
    ]
    argv += ["--root", str(cmu_dir), "--locomotion", "walk", "--duration", "3"]
    argv += ["--left", "punch:0.3,2.4,2.0", "--right", "drink", "--clamp", "-o", "cmu.bvh"]  # far above: clamped
    proc = run(argv, tmp_path)
    assert proc.returncode == 0, proc.stderr
    left = json.loads(proc.stdout)["hands"]["left"]
    assert left["reachable"] is False and left["clamped_target"] is not None
    assert load_bvh(tmp_path / "cmu.bvh").num_frames == 181
