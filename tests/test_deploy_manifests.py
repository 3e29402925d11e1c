"""The Kubernetes manifests in deploy/: parsed, checked against the service, and loaded into the
Kubernetes API's own object models (the official `kubernetes` Python client, offline).

A model loaded from a manifest is serialised back and compared with the manifest: the client
drops keys it does not know, so a misspelt field shows up as a difference and fails the test.
Required fields are checked by the client's own (pydantic) models. KubeRay's RayService is a
custom resource (no class in the client): its pod templates are loaded as V1PodTemplateSpec
the same way, its Serve config is validated by service.cluster.ClusterOptions (unknown keys
fail), and the rest of its keys are checked by hand below against the sets we use.

    python -m pytest -q tests/test_deploy_manifests.py
"""

from __future__ import annotations

import json
import tomllib
from typing import Any

import pytest
import yaml
from conftest import REPO_ROOT
from kubernetes.client import ApiClient
from pydantic import ValidationError

from service.cluster import ClusterOptions, app_builder
from service.settings import Settings

DEPLOY = REPO_ROOT / "deploy"
ENV_PREFIX = "MASKGRASP_"


def load_as(document: dict[str, Any], model: str) -> Any:
    """`document` as a kubernetes client model; fails when a field is unknown or misspelt."""
    client = ApiClient()
    loaded = client.deserialize(json.dumps(document), model, "application/json")
    assert client.sanitize_for_serialization(loaded) == document, f"unknown fields in {model}"
    return loaded


def documents(name: str) -> dict[str, dict[str, Any]]:
    parsed = list(yaml.safe_load_all((DEPLOY / name).read_text()))
    return {document["kind"]: document for document in parsed if document}


def settings_from(env: list[dict[str, Any]]) -> Settings:
    """Every MASKGRASP_* variable must be a Settings field, with a value it accepts."""
    fields = {ENV_PREFIX + name.upper() for name in Settings.model_fields}
    values: dict[str, Any] = {}
    for variable in env:
        name = variable["name"]
        if name.startswith(ENV_PREFIX):
            assert name in fields, f"{name} is not a setting in service/settings.py"
            values[name[len(ENV_PREFIX) :].lower()] = variable.get("value", "from-the-pod")
    return Settings.model_validate(values)


def test_loader_refuses_a_misspelt_field() -> None:
    """The check this file relies on: a typo is caught, not silently dropped."""
    probe = {"httpGet": {"path": "/readyz", "port": 8000}, "periodSecond": 5}
    with pytest.raises(AssertionError, match="unknown fields"):
        load_as({"name": "x", "image": "x", "readinessProbe": probe}, "V1Container")
    probe = {"httpGet": {"path": "/readyz", "prot": 8000}}  # a required field misspelt
    with pytest.raises(ValidationError):
        load_as({"name": "x", "image": "x", "readinessProbe": probe}, "V1Container")


def test_deployment_service_and_hpa() -> None:
    manifests = documents("deployment.yaml")
    assert set(manifests) == {"Deployment", "Service", "HorizontalPodAutoscaler"}
    deployment = load_as(manifests["Deployment"], "V1Deployment")
    service = load_as(manifests["Service"], "V1Service")
    hpa = load_as(manifests["HorizontalPodAutoscaler"], "V2HorizontalPodAutoscaler")

    pod = deployment.spec.template
    assert deployment.spec.selector.match_labels.items() <= pod.metadata.labels.items()
    (container,) = pod.spec.containers
    settings = settings_from(
        manifests["Deployment"]["spec"]["template"]["spec"]["containers"][0]["env"]
    )
    ports = {port.name: port.container_port for port in container.ports}
    assert ports == {"http": settings.port}
    assert settings.host == "0.0.0.0"
    assert container.readiness_probe.http_get.path == "/readyz"
    assert container.liveness_probe.http_get.path == "/healthz"
    for probe in (container.readiness_probe, container.liveness_probe, container.startup_probe):
        assert probe.http_get.port in ports
    assert container.resources.requests["cpu"] and container.resources.limits["memory"]
    assert settings.resolved_intra_op_threads() <= int(container.resources.limits["cpu"])
    assert pod.spec.termination_grace_period_seconds > settings.graceful_shutdown_s
    replica_id = next(v for v in container.env if v.name == ENV_PREFIX + "REPLICA_ID")
    assert replica_id.value_from.field_ref.field_path == "metadata.name"

    assert service.spec.selector == pod.metadata.labels
    (service_port,) = service.spec.ports
    assert service_port.target_port in ports or service_port.target_port == settings.port

    target = hpa.spec.scale_target_ref
    assert (target.kind, target.name) == ("Deployment", deployment.metadata.name)
    assert 1 <= hpa.spec.min_replicas <= hpa.spec.max_replicas


def test_rayservice() -> None:
    manifest = documents("rayservice.yaml")["RayService"]
    assert manifest["apiVersion"] == "ray.io/v1"
    spec = manifest["spec"]
    assert set(spec) == {"serveConfigV2", "rayClusterConfig"}
    serve_config = yaml.safe_load(spec["serveConfigV2"])
    (application,) = serve_config["applications"]
    assert set(application) == {"name", "route_prefix", "import_path", "args"}
    assert application["import_path"] == "service.cluster:app_builder"
    assert application["route_prefix"] == "/"
    options = ClusterOptions.model_validate(application["args"])  # unknown keys fail here
    assert options.autoscaling
    app_builder(application["args"])  # the same call Serve makes (builds, deploys nothing)

    cluster = spec["rayClusterConfig"]
    assert set(cluster) == {
        "rayVersion",
        "enableInTreeAutoscaling",
        "headGroupSpec",
        "workerGroupSpecs",
    }
    project = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["project"]
    assert f"ray[serve]=={cluster['rayVersion']}" in project["optional-dependencies"]["cluster"]
    head = cluster["headGroupSpec"]
    assert set(head) == {"rayStartParams", "template"}
    assert head["rayStartParams"]["num-cpus"] == "0"  # the head holds no replica
    head_pod = load_as(head["template"], "V1PodTemplateSpec")
    (head_container,) = head_pod.spec.containers
    assert 8000 in {port.container_port for port in head_container.ports}  # Serve's proxy
    settings_from(head["template"]["spec"]["containers"][0]["env"])
    group_keys = {
        "groupName",
        "replicas",
        "minReplicas",
        "maxReplicas",
        "rayStartParams",
        "template",
    }
    for group in cluster["workerGroupSpecs"]:
        assert set(group) == group_keys
        assert group["minReplicas"] <= group["replicas"] <= group["maxReplicas"]
        pod = load_as(group["template"], "V1PodTemplateSpec")
        (container,) = pod.spec.containers
        settings_from(group["template"]["spec"]["containers"][0]["env"])
        ray_cpus = float(group["rayStartParams"]["num-cpus"])
        assert ray_cpus == float(container.resources.limits["cpu"])
        assert ray_cpus >= options.replica_cpus
        assert container.image == head_container.image
