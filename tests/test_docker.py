"""The Docker images, built by scripts/container.sh with podman, as the README's "Run it with
Docker" section says to run them.

- default image: answers POST /grasp, has neither torch nor Ray inside, runs as a non-root user
  on a read-only root filesystem (as deploy/deployment.yaml runs it), has a HEALTHCHECK, stays
  under 800 MB, takes its configuration from ``-e MASKGRASP_*`` and serves a mounted model
  folder;
- `cluster` target: ``python -m service.cluster`` with two Ray Serve replicas answers POST
  /grasp from both, without torch.

Fails (never skips) when podman is missing. Slow: the first builds take minutes.

    python -m pytest -q tests/test_docker.py -s     # -s prints the image sizes
"""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest
from conftest import DEFAULT_MODEL_DIR, REPO_ROOT, free_port
from PIL import Image

CONTAINER_SCRIPT = REPO_ROOT / "scripts" / "container.sh"
MAX_IMAGE_BYTES = 800 * 1000 * 1000


def run_script(*args: str, timeout: float) -> str:
    completed = subprocess.run(
        [str(CONTAINER_SCRIPT), *args],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert completed.returncode == 0, completed.stdout[-3000:] + completed.stderr[-3000:]
    return completed.stdout.strip()


def in_container(name: str, *command: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["podman", "exec", name, *command], capture_output=True, text=True)


def camera_jpeg() -> bytes:
    buffer = io.BytesIO()
    Image.new("RGB", (640, 480), (120, 80, 60)).save(buffer, "JPEG")
    return buffer.getvalue()


def post_grasp(base: str) -> httpx.Response:
    return httpx.post(
        base + "/grasp",
        files={"image": ("scene.jpg", camera_jpeg(), "image/jpeg")},
        data={"prompt": "the red mug"},
        timeout=120,
    )


def wait_ready(base: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if httpx.get(base + "/readyz", timeout=2).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.5)
    raise TimeoutError(f"{base}/readyz never answered 200")


@pytest.mark.slow
def test_container_serves_grasps_without_torch(tmp_path: Path) -> None:
    assert shutil.which("podman"), "podman is required (scripts/install_system_tools.sh)"
    run_script("build", timeout=1500)
    size = int(run_script("size", timeout=60))
    print(f"\nimage maskgrasp:latest: {size / 1e6:.0f} MB")
    assert size <= MAX_IMAGE_BYTES
    inspect = subprocess.run(
        ["podman", "image", "inspect", "maskgrasp:latest"], capture_output=True, text=True
    )
    config = json.loads(inspect.stdout)[0]
    healthcheck = config.get("Healthcheck") or config.get("Config", {}).get("Healthcheck")
    assert healthcheck and "/healthz" in " ".join(healthcheck.get("Test", []))
    # A model folder of our own, mounted read-only: the card's name shows it is the one served.
    mounted = shutil.copytree(DEFAULT_MODEL_DIR, tmp_path / "mine")
    card = json.loads((mounted / "card.json").read_text())
    card["name"] = "mounted-model"
    (mounted / "card.json").write_text(json.dumps(card))
    mounted.chmod(0o755)
    port = free_port()
    options = ["-v", f"{mounted}:/models/mine:ro", "-e", "MASKGRASP_MODEL_DIR=/models/mine"]
    options += ["-e", "MASKGRASP_REPLICA_ID=robot-cell-7", "--read-only"]
    name = run_script("run", str(port), *options, timeout=240).splitlines()[-1]
    try:
        base = f"http://127.0.0.1:{port}"
        wait_ready(base, timeout_s=60)
        response = post_grasp(base)
        assert response.status_code == 200, response.text
        assert response.json()["image"] == {"width": 640, "height": 480}
        assert response.json()["model"]["name"] == "mounted-model"
        assert response.headers["x-maskgrasp-replica"] == "robot-cell-7"
        for module in ("torch", "ray"):
            missing = in_container(name, "python3", "-c", f"import {module}")
            assert missing.returncode != 0 and f"No module named '{module}'" in missing.stderr
        assert in_container(name, "id", "-u").stdout.strip() not in ("", "0")
    finally:
        run_script("stop", name, timeout=60)


@pytest.mark.slow
def test_cluster_image_serves_from_two_replicas() -> None:
    assert shutil.which("podman"), "podman is required (scripts/install_system_tools.sh)"
    run_script("build", "cluster", timeout=2400)
    print(
        f"\nimage maskgrasp:cluster: {int(run_script('size', 'cluster', timeout=60)) / 1e6:.0f} MB"
    )
    port = free_port()
    # Two replicas of one thread on this 2-core machine.
    options = ["cluster", "-e", "MASKGRASP_INTRA_OP_THREADS=1"]
    name = run_script("run", str(port), *options, timeout=400).splitlines()[-1]
    try:
        base = f"http://127.0.0.1:{port}"
        wait_ready(base, timeout_s=120)
        replicas: set[str] = set()
        with ThreadPoolExecutor(4) as pool:
            for _ in range(5):
                answers = list(pool.map(lambda _: post_grasp(base), range(8)))
                assert all(answer.status_code == 200 for answer in answers), answers[0].text
                replicas |= {answer.headers["x-maskgrasp-replica"] for answer in answers}
                if len(replicas) == 2:
                    break
        assert len(replicas) == 2, replicas
        missing = in_container(name, "python3", "-c", "import torch")
        assert missing.returncode != 0 and "No module named 'torch'" in missing.stderr
        assert in_container(name, "id", "-u").stdout.strip() not in ("", "0")
    finally:
        run_script("stop", name, timeout=60)
