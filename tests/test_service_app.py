"""The app's lifecycle and settings: readiness before/after a failed load, CORS, structured logs,
settings parsing. Apps with a fake loader are served by a real uvicorn in this process
(conftest_server.serve_app); the rest use live server processes."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from types import SimpleNamespace

import httpx
import pytest
import websockets
from conftest_server import serve_app
from motionsplice.errors import ManifestError
from motionsplice.method.request import Limits
from motionsplice.method.splicer import SpliceResult
from motionsplice.server.app import create_app
from motionsplice.server.settings import Settings
from pydantic import ValidationError


def _settings(**kw) -> Settings:
    return Settings(exit_on_load_error=False, rate_limit_per_s=0, **kw)


async def _first_stream_message(url: str) -> tuple[dict, int]:
    async with websockets.connect(url) as ws:
        message = json.loads(await ws.recv())
        await ws.wait_closed()
        return message, ws.close_code


def test_ready_only_after_loading_and_api_503_meanwhile():
    release = threading.Event()

    def slow_loader(settings):
        release.wait(10)
        raise ManifestError("test loader: released")

    try:
        with serve_app(create_app(_settings(), loader=slow_loader)) as url:
            assert httpx.get(url + "/healthz").status_code == 200  # alive while loading
            r = httpx.get(url + "/readyz")
            assert r.status_code == 503 and r.json()["error"]["code"] == "not_ready"
            assert r.headers["retry-after"] == "1"
            r = httpx.post(url + "/v1/splices", json={"locomotion": "walk"})
            assert r.status_code == 503 and r.json()["error"]["code"] == "not_ready"
            message, close_code = asyncio.run(_first_stream_message(url.replace("http", "ws") + "/v1/stream"))
            assert message["code"] == "not_ready" and close_code == 1013
    finally:
        release.set()


def test_a_failed_load_is_reported_not_hidden():
    def broken_loader(settings):
        raise ManifestError("manifest.toml: [[locomotion]] 'walk' has no clip")

    with serve_app(create_app(_settings(), loader=broken_loader)) as url:
        deadline = time.monotonic() + 5
        while httpx.get(url + "/readyz").json()["error"]["code"] == "not_ready" and time.monotonic() < deadline:
            time.sleep(0.02)
        r = httpx.get(url + "/readyz")
        assert r.status_code == 503 and r.json()["error"]["code"] == "load_failed"
        assert "has no clip" in r.json()["error"]["message"]


@pytest.mark.parametrize("origins", [["https://game.example"], []])
def test_cors_follows_the_setting(origins):
    def no_database(settings):
        raise ManifestError("not needed: CORS preflights never reach the API")

    with serve_app(create_app(_settings(cors_origins=origins), loader=no_database)) as url:
        r = httpx.options(
            url + "/v1/clips", headers={"Origin": "https://game.example", "Access-Control-Request-Method": "GET"}
        )
        if origins:
            assert r.status_code == 200
            assert r.headers["access-control-allow-origin"] == "https://game.example"
        else:
            assert "access-control-allow-origin" not in r.headers


def test_settings_read_lists_paths_and_limits(monkeypatch):
    monkeypatch.setenv("MOTIONSPLICE_CORS_ORIGINS", "https://a.example, https://b.example")
    monkeypatch.setenv("MOTIONSPLICE_DATA", "db.toml")
    settings = Settings()
    assert settings.cors_origins == ["https://a.example", "https://b.example"] and settings.data == "db.toml"
    monkeypatch.setenv("MOTIONSPLICE_CORS_ORIGINS", "")
    assert Settings().cors_origins == []
    # The limits default to the library's and are the splicer's when set.
    assert Settings().limits() == Limits()
    monkeypatch.setenv("MOTIONSPLICE_MAX_DURATION_S", "120")
    monkeypatch.setenv("MOTIONSPLICE_MIN_HEIGHT_M", "1.0")
    assert Settings().limits() == Limits(max_duration_s=120.0, min_height_m=1.0)
    monkeypatch.setenv("MOTIONSPLICE_MIN_HEIGHT_M", "3.0")  # above the 2.5 m maximum
    with pytest.raises(ValidationError, match="min_height_m"):
        Settings()


def test_a_kubernetes_service_link_in_motionsplice_port_is_named(monkeypatch):
    monkeypatch.setenv("MOTIONSPLICE_PORT", "tcp://10.0.0.7:80")
    with pytest.raises(ValidationError, match="enableServiceLinks"):
        Settings()


def test_live_server_logs_are_json_lines_with_request_ids(live_server):
    httpx.get(live_server.base_url + "/v1/clips", headers={"X-Request-ID": "log-check-42"})
    time.sleep(0.2)
    entries = [json.loads(line) for line in live_server.log_lines() if line.startswith("{")]
    assert entries and all({"ts", "level", "logger", "msg"} <= set(e) for e in entries)
    mine = [e for e in entries if e.get("request_id") == "log-check-42"]
    assert mine and mine[-1]["msg"] == "request" and mine[-1]["route"] == "/v1/clips" and mine[-1]["status"] == 200
    assert any(e["msg"] == "ready" and "load_s" in e for e in entries)


def test_serve_loads_a_manifest_given_by_data(cmu_dir):
    from conftest_server import REPO, start_server

    manifest = REPO / "tests" / "data" / "cmu_manifest.toml"
    with start_server(data=str(manifest), data_root=str(cmu_dir)) as server:
        clips = httpx.get(server.base_url + "/v1/clips").json()
        assert clips["database"] != "builtin" and "walk_veer" in {c["id"] for c in clips["locomotion"]}
        r = httpx.post(server.base_url + "/v1/splices", json={"locomotion": "walk_veer", "duration_s": 1.0}, timeout=60)
        assert r.status_code == 200 and r.json()["report"]["frame_count"] >= 60


def test_a_splice_whose_client_left_while_it_waited_is_never_computed():
    computed = []

    class SlowBackend:
        name = "slow"

        def splice(self, request):
            computed.append(request.duration_s)
            time.sleep(1.0)
            return SpliceResult(clip=SimpleNamespace(num_frames=1), report={"duration_s": request.duration_s})

    settings = _settings(compute_workers=1, compute_processes=False, compute_jobs_per_client=10)
    with serve_app(create_app(settings, loader=lambda s: SlowBackend())) as url:
        deadline = time.monotonic() + 5
        while httpx.get(url + "/readyz").status_code != 200 and time.monotonic() < deadline:
            time.sleep(0.02)

        async def main() -> httpx.Response:
            async with httpx.AsyncClient(base_url=url, timeout=10) as c:
                first = asyncio.create_task(c.post("/v1/splices", json={"locomotion": "walk", "duration_s": 4}))
                await asyncio.sleep(0.3)  # the first splice holds the only worker
                async with httpx.AsyncClient(base_url=url, timeout=0.3) as leaving:
                    with pytest.raises(httpx.ReadTimeout):  # gives up and closes while queued
                        await leaving.post("/v1/splices", json={"locomotion": "walk", "duration_s": 5})
                answer = await first
            await asyncio.sleep(1.5)  # longer than a splice: the abandoned one would have run by now
            return answer

        answer = asyncio.run(main())
        metrics = httpx.get(url + "/metrics").text
    assert answer.status_code == 200 and answer.json()["report"] == {"duration_s": 4.0}
    assert computed == [4.0]
    assert "motionsplice_compute_abandoned_total 1.0" in metrics


def test_the_loaded_database_is_kept_out_of_the_garbage_collectors_sight():
    # Full collections over a loaded database paused the event loop for tens of milliseconds
    # (bench/abuse.py storm: stream p99 83 -> 13 ms with the freeze).
    import gc

    class ManyObjects:
        name = "many"

        def __init__(self):
            self.parts = [[i] for i in range(50_000)]

    frozen_before = gc.get_freeze_count()
    with serve_app(create_app(_settings(compute_processes=False), loader=lambda s: ManyObjects())) as url:
        deadline = time.monotonic() + 5
        while httpx.get(url + "/readyz").status_code != 200 and time.monotonic() < deadline:
            time.sleep(0.02)
        frozen_after = gc.get_freeze_count()
    gc.unfreeze()  # this test process's own objects back in sight
    assert frozen_after - frozen_before >= 50_000
