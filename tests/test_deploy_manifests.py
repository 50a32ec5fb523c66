"""Deployment files parse and validate against their schemas (no Docker engine runs here)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import kubernetes_validate
import pytest
import yaml

DOCKER = Path(__file__).resolve().parents[1] / "docker"
K8S_FILES = sorted((DOCKER / "k8s").glob("*.yaml"))


def test_k8s_folder_has_the_expected_kinds():
    kinds = {doc["kind"] for f in K8S_FILES for doc in yaml.safe_load_all(f.read_text()) if doc}
    assert {"Deployment", "Service", "HorizontalPodAutoscaler", "ConfigMap"} <= kinds


@pytest.mark.parametrize("path", K8S_FILES, ids=lambda p: p.name)
def test_k8s_manifest_validates(path: Path):
    for doc in yaml.safe_load_all(path.read_text()):
        if doc:
            kubernetes_validate.validate(doc, kubernetes_validate.latest_version(), strict=True)


def test_k8s_invalid_manifest_is_rejected():
    # The validator must be able to fail: a Deployment without a selector is invalid.
    doc = yaml.safe_load((DOCKER / "k8s" / "deployment.yaml").read_text())
    doc["spec"]["replicas"] = "two"
    with pytest.raises(kubernetes_validate.ValidationError):
        kubernetes_validate.validate(doc, kubernetes_validate.latest_version(), strict=True)


def test_deployment_probes_hit_the_service_endpoints():
    doc = yaml.safe_load((DOCKER / "k8s" / "deployment.yaml").read_text())
    container = doc["spec"]["template"]["spec"]["containers"][0]
    assert container["readinessProbe"]["httpGet"]["path"] == "/readyz"
    assert container["livenessProbe"]["httpGet"]["path"] == "/healthz"


def _check_compose(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "check_jsonschema", "--builtin-schema", "vendor.compose-spec", str(path)],
        capture_output=True,
        text=True,
    )


def test_compose_file_validates():
    result = _check_compose(DOCKER / "compose.yaml")
    assert result.returncode == 0, result.stdout + result.stderr


def test_compose_validation_can_fail(tmp_path: Path):
    bad = tmp_path / "compose.yaml"
    bad.write_text("services:\n  web:\n    ports: 8000\n    deploy: {replicas: many}\n")
    assert _check_compose(bad).returncode != 0


def test_compose_passes_websocket_upgrades_through_nginx():
    conf = (DOCKER / "nginx" / "nginx.conf").read_text()
    assert "proxy_set_header Upgrade $http_upgrade;" in conf
    assert "proxy_set_header Connection $connection_upgrade;" in conf
    compose = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    assert compose["services"]["motionsplice"]["deploy"]["replicas"] >= 2


def test_dockerfile_runs_as_non_root_with_readiness_healthcheck():
    text = (DOCKER / "Dockerfile").read_text()
    assert "python:3.11-slim" in text
    assert "\nUSER motionsplice" in text
    assert "/readyz" in text.split("HEALTHCHECK", 1)[1]


def _settings_from(env: dict[str, str]):
    from motionsplice.server.settings import Settings

    saved = dict(os.environ)
    try:
        os.environ.update(env)
        return Settings()
    finally:
        os.environ.clear()
        os.environ.update(saved)


def test_configmap_and_compose_settings_are_real_settings():
    from motionsplice.server.settings import Settings

    known = {f"MOTIONSPLICE_{name.upper()}" for name in Settings.model_fields}
    configmap = yaml.safe_load((DOCKER / "k8s" / "configmap.yaml").read_text())["data"]
    compose_env = yaml.safe_load((DOCKER / "compose.yaml").read_text())["services"]["motionsplice"]["environment"]
    deployment = yaml.safe_load((DOCKER / "k8s" / "deployment.yaml").read_text())
    secret_env = [e["name"] for e in deployment["spec"]["template"]["spec"]["containers"][0]["env"]]
    for name in [*configmap, *compose_env, *secret_env]:
        assert name in known, f"{name} is not a setting"
    settings = _settings_from(configmap)  # the values parse as the service reads them
    assert settings.max_streams == int(configmap["MOTIONSPLICE_MAX_STREAMS"])
    assert settings.cors_origins == []
