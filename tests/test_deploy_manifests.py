"""deploy/'s compose file, Kubernetes manifests and balancer config, checked statically: ports, probes,
labels and the affinity key agree with each other and with the server's and client's own defaults."""

from __future__ import annotations

import re
from pathlib import Path

import yaml
from slotvla_client import EPISODE_KEY
from slotvla_server.settings import ServerSettings

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
GRPC_PORT = ServerSettings.model_fields["port"].default
METRICS_PORT = ServerSettings.model_fields["metrics_port"].default
GRACE_S = ServerSettings.model_fields["grace_s"].default


def kube() -> dict[tuple[str, str], dict]:
    """{(kind, name): manifest} of every document under deploy/kubernetes/."""
    out = {}
    for path in sorted((DEPLOY / "kubernetes").glob("*.yaml")):
        for doc in yaml.safe_load_all(path.read_text()):
            out[doc["kind"], doc["metadata"]["name"]] = doc
    return out


def nginx_conf() -> str:
    return (DEPLOY / "balancer" / "nginx.conf").read_text()


def test_the_balancer_hashes_on_the_key_the_client_sends():
    # nginx names a request header `foo-bar` $http_foo_bar
    variable = "$http_" + EPISODE_KEY.replace("-", "_")
    for conf in (nginx_conf(), kube()["ConfigMap", "slotvla-balancer"]["data"]["nginx.conf"]):
        assert re.search(rf"^\s*hash {re.escape(variable)} consistent;", conf, flags=re.M)
        assert re.search(rf"^\s*listen {GRPC_PORT} http2;", conf, flags=re.M)
        assert "grpc_pass grpc://slotvla;" in conf
        assert "client_max_body_size 0;" in conf  # a streamed episode is one long request body


def test_compose_replicas_are_the_balancers_upstreams():
    compose = yaml.safe_load((DEPLOY / "compose.yaml").read_text())
    services = compose["services"]
    upstreams = re.findall(r"^\s*server (\S+):(\d+) ", nginx_conf(), flags=re.M)
    replicas = sorted(name for name in services if name != "balancer")
    assert sorted(host for host, _ in upstreams) == replicas
    assert {int(port) for _, port in upstreams} == {GRPC_PORT}
    for name in replicas:
        service = services[name]
        assert any(v.endswith(":/models/checkpoint:ro") for v in service["volumes"])
        checkpoint = service["volumes"][0].split(":")[0]
        assert (DEPLOY / checkpoint / "config.json").exists(), checkpoint
        assert service["environment"]["SLOTVLA_PORT"] == str(GRPC_PORT)
        assert service["stop_signal"] == "SIGTERM"
        assert int(service["stop_grace_period"].rstrip("s")) > GRACE_S
    balancer = services["balancer"]
    assert "./balancer/nginx.conf:/etc/nginx/nginx.conf:ro" in balancer["volumes"]
    assert balancer["ports"] == [f"{GRPC_PORT}:{GRPC_PORT}"]
    assert {name: c["condition"] for name, c in balancer["depends_on"].items()} == dict.fromkeys(
        replicas, "service_healthy"
    )


def _container(deployment: dict) -> dict:
    (container,) = deployment["spec"]["template"]["spec"]["containers"]
    return container


def test_kubernetes_replicas_probe_the_grpc_health_service_on_the_served_port():
    k = kube()
    deployment = k["Deployment", "slotvla"]
    pod = deployment["spec"]["template"]
    assert deployment["spec"]["selector"]["matchLabels"].items() <= pod["metadata"]["labels"].items()
    container = _container(deployment)
    ports = {p["name"]: p["containerPort"] for p in container["ports"]}
    assert ports == {"grpc": GRPC_PORT, "metrics": METRICS_PORT}
    env = {e["name"]: e["value"] for e in container["env"]}
    assert env["SLOTVLA_PORT"] == str(GRPC_PORT) and env["SLOTVLA_METRICS_PORT"] == str(METRICS_PORT)
    for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
        assert container[probe]["grpc"] == {"port": GRPC_PORT}, probe
    assert pod["spec"]["terminationGracePeriodSeconds"] > float(env["SLOTVLA_GRACE_S"])
    mounts = {m["name"]: m for m in container["volumeMounts"]}
    assert mounts["checkpoint"]["mountPath"] == env["SLOTVLA_CHECKPOINT"] and mounts["checkpoint"]["readOnly"]

    service = k["Service", "slotvla-replicas"]
    assert service["spec"]["clusterIP"] == "None"  # headless: the balancer sees every pod
    assert service["spec"]["selector"] == deployment["spec"]["selector"]["matchLabels"]
    assert {p["targetPort"] for p in service["spec"]["ports"]} == set(ports)


def test_kubernetes_balancer_resolves_the_replicas_and_serves_the_clients_service():
    k = kube()
    conf = k["ConfigMap", "slotvla-balancer"]["data"]["nginx.conf"]
    replicas = k["Service", "slotvla-replicas"]
    namespace = replicas["metadata"]["namespace"]
    assert re.search(
        rf"^\s*server {replicas['metadata']['name']}\.{namespace}\.svc\.cluster\.local:{GRPC_PORT} resolve ",
        conf,
        flags=re.M,
    )
    assert re.search(r"^\s*zone slotvla ", conf, flags=re.M) and re.search(r"^\s*resolver ", conf, flags=re.M)

    # the same file as deploy/balancer/nginx.conf, but for how the replicas are found
    def common(text: str) -> list[str]:
        return [
            line for line in text.splitlines()
            if not re.match(r"\s*(server \S+:\d+ |zone |resolver |# every ready pod)", line)
        ]  # fmt: skip

    assert common(conf) == common(nginx_conf())

    balancer = k["Deployment", "slotvla-balancer"]
    container = _container(balancer)
    assert [p["containerPort"] for p in container["ports"]] == [GRPC_PORT]
    assert container["readinessProbe"]["grpc"] == {"port": GRPC_PORT}
    (mount,) = container["volumeMounts"]
    volumes = {v["name"]: v for v in balancer["spec"]["template"]["spec"]["volumes"]}
    assert volumes[mount["name"]]["configMap"]["name"] == "slotvla-balancer"
    assert mount["mountPath"] == "/etc/nginx/nginx.conf" and mount["subPath"] == "nginx.conf"
    front = k["Service", "slotvla"]
    assert front["spec"]["selector"] == balancer["spec"]["selector"]["matchLabels"]
    assert front["spec"]["ports"][0]["port"] == GRPC_PORT
    namespaced = [doc for doc in k.values() if doc["kind"] != "Namespace"]
    assert {doc["metadata"]["namespace"] for doc in namespaced} == {namespace}
    assert ("Namespace", namespace) in k
