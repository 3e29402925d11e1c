"""Cluster mode (service/cluster.py) on a real Ray cluster on loopback, with the shipped model.

One cluster for the module: ``ray.init(num_cpus=2, include_dashboard=False)``, two engine
replicas of 0.5 CPU and one thread each (the machine has 2 cores, shared). The replicas run
with torch made unimportable (conftest's sitecustomize), so a start proves they never import it.

- two replicas answer POST /grasp and requests reach both (X-Maskgrasp-Replica);
- GET /openapi.json through the cluster equals the repository's openapi.json;
- killing one replica's process during a burst loses no request for maskgrasp_client (the
  ingress answers 503 + Retry-After for the requests that replica held, never 500), and Ray
  brings a replacement up that answers too.

    python -m pytest -q tests/test_cluster.py
"""

from __future__ import annotations

import io
import json
import os
import signal
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest
import ray
from conftest import BLOCK_TORCH_SOURCE, REPO_ROOT, free_port
from PIL import Image
from ray import serve

from maskgrasp_client import GraspClient
from service.cluster import APP_NAME, ClusterOptions, build_application

REPLICA_HEADER = "x-maskgrasp-replica"
ENGINE_PROCESS_TITLE = f"ray::ServeReplica:{APP_NAME}:EngineReplica"


@dataclass
class Cluster:
    base_url: str

    def replica_pids(self) -> set[int]:
        """Engine replica processes, found by the title Ray gives them."""
        pids = set()
        for entry in Path("/proc").iterdir():
            if entry.name.isdigit():
                try:
                    title = (entry / "cmdline").read_bytes().split(b"\0")[0].decode().strip()
                except OSError:
                    continue
                # While it runs a method Ray appends it: "...EngineReplica.handle_request".
                if title.split(".")[0] == ENGINE_PROCESS_TITLE:
                    pids.add(int(entry.name))
        return pids

    def running_engine_replicas(self) -> int:
        deployment = serve.status().applications[APP_NAME].deployments["EngineReplica"]
        return sum(n for state, n in deployment.replica_states.items() if state == "RUNNING")


def scene_png() -> bytes:
    """A small tabletop-like picture: a light table with a few coloured blocks."""
    image = np.full((240, 320, 3), (200, 190, 170), dtype=np.uint8)
    image[60:120, 40:120] = (200, 30, 30)
    image[140:200, 180:260] = (30, 60, 200)
    image[90:110, 200:300] = (40, 160, 60)
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, "PNG")
    return buffer.getvalue()


def post_grasp(base_url: str, prompt: str = "the red block") -> httpx.Response:
    return httpx.post(
        base_url + "/grasp",
        files={"image": ("scene.png", scene_png(), "image/png")},
        data={"prompt": prompt},
        timeout=60,
    )


@pytest.fixture(scope="module")
def cluster(default_model_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    hook_dir = tmp_path_factory.mktemp("no_torch")
    (hook_dir / "sitecustomize.py").write_text(BLOCK_TORCH_SOURCE)
    env = {
        "MASKGRASP_MODEL_DIR": str(default_model_dir),
        "MASKGRASP_INTRA_OP_THREADS": "1",
        "MASKGRASP_WARMUP_RUNS": "1",
        "PYTHONPATH": os.pathsep.join([str(hook_dir), str(REPO_ROOT)]),
    }
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        port = free_port()
        serve.start(http_options={"host": "127.0.0.1", "port": port})
        options = ClusterOptions(replicas=2, replica_cpus=0.5, env=env)
        serve.run(build_application(options), name=APP_NAME, route_prefix="/")
        yield Cluster(f"http://127.0.0.1:{port}")
    finally:
        serve.shutdown()
        ray.shutdown()


def answering_replicas(cluster: Cluster, until: int, rounds: int = 5) -> set[str]:
    """Replica ids seen in a few concurrent rounds of POST /grasp, once `until` are seen."""
    seen: set[str] = set()
    with ThreadPoolExecutor(4) as pool:
        for _ in range(rounds):
            answers = list(pool.map(lambda _: post_grasp(cluster.base_url), range(8)))
            assert all(answer.status_code == 200 for answer in answers), answers
            seen |= {answer.headers[REPLICA_HEADER] for answer in answers}
            if len(seen) >= until:
                break
    return seen


def test_two_replicas_answer_and_share_requests(cluster: Cluster) -> None:
    assert len(cluster.replica_pids()) == 2
    with ThreadPoolExecutor(4) as pool:
        answers = list(pool.map(lambda _: post_grasp(cluster.base_url), range(16)))
    for answer in answers:
        assert answer.status_code == 200, answer.text
        body = answer.json()
        assert body["image"] == {"width": 320, "height": 240}
        assert answer.headers["x-request-id"] == body["request_id"]  # one id through Ray
    replicas = {answer.headers[REPLICA_HEADER] for answer in answers}
    assert len(replicas) == 2, replicas
    # Every answer carries the header, errors and health checks included.
    refused = httpx.post(cluster.base_url + "/grasp", data={"prompt": "a mug"}, timeout=30)
    assert refused.status_code in (415, 422) and refused.headers[REPLICA_HEADER]
    assert refused.json()["error"]["code"]
    assert httpx.get(cluster.base_url + "/readyz", timeout=30).headers[REPLICA_HEADER]


def test_openapi_is_the_repository_schema(cluster: Cluster) -> None:
    served = httpx.get(cluster.base_url + "/openapi.json", timeout=30)
    assert served.status_code == 200
    assert served.json() == json.loads((REPO_ROOT / "openapi.json").read_text())


def test_killing_a_replica_loses_no_request(cluster: Cluster) -> None:
    original_pids = cluster.replica_pids()
    assert len(original_pids) == 2
    before = answering_replicas(cluster, until=2)
    assert len(before) == 2, before
    statuses: list[tuple[int, str | None]] = []
    done: list[str] = []
    lock = threading.Lock()

    def record(response: httpx.Response) -> None:
        with lock:
            statuses.append((response.status_code, response.headers.get("retry-after")))

    def send_many(count: int) -> None:
        with GraspClient(cluster.base_url, timeout_s=60) as client:
            client._http.event_hooks["response"].append(record)  # every attempt, retries too
            for _ in range(count):
                result = client.grasp(scene_png(), "the blue block")
                with lock:
                    done.append(result.request_id)

    senders = [threading.Thread(target=send_many, args=(12,)) for _ in range(6)]
    for sender in senders:
        sender.start()
    deadline = time.monotonic() + 60
    while len(done) < 12 and time.monotonic() < deadline:
        time.sleep(0.02)
    victim = min(original_pids)
    os.kill(victim, signal.SIGKILL)  # the replica's process, mid-burst
    for sender in senders:
        sender.join(timeout=120)
    assert len(done) == 72, f"{len(done)} of 72 answered; statuses {statuses}"
    assert all(status in (200, 503) for status, _ in statuses), statuses
    assert all(retry is not None for status, retry in statuses if status == 503), statuses
    print(f"\n{sum(status == 503 for status, _ in statuses)} answers were 503 and retried")

    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        pids = cluster.replica_pids()
        if len(pids) == 2 and victim not in pids and cluster.running_engine_replicas() == 2:
            break
        time.sleep(0.5)
    assert victim not in cluster.replica_pids()
    assert cluster.running_engine_replicas() == 2, serve.status()
    seen_after = answering_replicas(cluster, until=2)
    assert seen_after - before, f"no answer from a replacement replica: {seen_after} {before}"
