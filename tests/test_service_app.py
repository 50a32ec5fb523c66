"""In-process checks of the app's lifecycle and settings (the live-server tests cover the rest):
readiness before/after a failed load, CORS, structured logs."""

from __future__ import annotations

import json
import threading
import time

import pytest
from fastapi.testclient import TestClient
from motionsplice.errors import ManifestError
from motionsplice.server.app import create_app
from motionsplice.server.settings import Settings


def _settings(**kw) -> Settings:
    return Settings(exit_on_load_error=False, rate_limit_per_s=0, **kw)


def test_ready_only_after_loading_and_api_503_meanwhile():
    release = threading.Event()

    def slow_loader(settings):
        release.wait(10)
        raise ManifestError("test loader: released")

    with TestClient(create_app(_settings(), loader=slow_loader)) as client:
        assert client.get("/healthz").status_code == 200  # alive while loading
        r = client.get("/readyz")
        assert r.status_code == 503 and r.json()["error"]["code"] == "not_ready"
        assert r.headers["retry-after"] == "1"
        r = client.post("/v1/splices", json={"locomotion": "walk"})
        assert r.status_code == 503 and r.json()["error"]["code"] == "not_ready"
        with client.websocket_connect("/v1/stream") as ws:
            assert json.loads(ws.receive_text())["code"] == "not_ready"
        release.set()


def test_a_failed_load_is_reported_not_hidden():
    def broken_loader(settings):
        raise ManifestError("manifest.toml: [[locomotion]] 'walk' has no clip")

    with TestClient(create_app(_settings(), loader=broken_loader)) as client:
        deadline = time.monotonic() + 5
        while client.get("/readyz").json()["error"]["code"] == "not_ready" and time.monotonic() < deadline:
            time.sleep(0.02)
        r = client.get("/readyz")
        assert r.status_code == 503 and r.json()["error"]["code"] == "load_failed"
        assert "has no clip" in r.json()["error"]["message"]


@pytest.mark.parametrize("origins", [["https://game.example"], []])
def test_cors_follows_the_setting(origins):
    def no_database(settings):
        raise ManifestError("not needed: CORS preflights never reach the API")

    app = create_app(_settings(cors_origins=origins), loader=no_database)
    with TestClient(app) as client:
        r = client.options(
            "/v1/clips",
            headers={"Origin": "https://game.example", "Access-Control-Request-Method": "GET"},
        )
        if origins:
            assert r.status_code == 200
            assert r.headers["access-control-allow-origin"] == "https://game.example"
        else:
            assert "access-control-allow-origin" not in r.headers


def test_list_settings_read_json_or_commas(monkeypatch):
    monkeypatch.setenv("MOTIONSPLICE_CORS_ORIGINS", "https://a.example, https://b.example")
    monkeypatch.setenv("MOTIONSPLICE_DATA", '["db.toml"]')
    settings = Settings()
    assert settings.cors_origins == ["https://a.example", "https://b.example"] and settings.data == ["db.toml"]
    monkeypatch.setenv("MOTIONSPLICE_CORS_ORIGINS", "")
    assert Settings().cors_origins == []


def test_live_server_logs_are_json_lines_with_request_ids(live_server):
    import httpx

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
        import httpx

        clips = httpx.get(server.base_url + "/v1/clips").json()
        assert clips["database"] != "builtin" and "walk_veer" in {c["id"] for c in clips["locomotion"]}
        r = httpx.post(server.base_url + "/v1/splices", json={"locomotion": "walk_veer", "duration_s": 1.0}, timeout=60)
        assert r.status_code == 200 and r.json()["report"]["frame_count"] >= 60


def test_a_bad_manifest_stops_the_server_with_a_reason(tmp_path):
    from conftest_server import launch_server, stop_server

    server = launch_server(data=str(tmp_path / "missing.toml"))
    try:
        # The loader's failure makes the process shut itself down (TimeoutExpired if it kept running).
        server.process.wait(timeout=120)
        lines = [json.loads(line) for line in server.log_lines() if line.startswith("{")]
        failed = [e for e in lines if e["msg"] == "database load failed"]
        assert failed and "missing.toml" in failed[0]["error"]
    finally:
        stop_server(server)
