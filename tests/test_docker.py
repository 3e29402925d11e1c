"""The runtime image, built by scripts/container.sh with podman: it answers POST /grasp, has no
torch inside, runs as a non-root user, has a HEALTHCHECK, and stays under 800 MB.

Fails (never skips) when podman is missing. Slow: the first build takes minutes.

    python -m pytest -q tests/test_docker.py -s     # -s prints the image size
"""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import time

import httpx
import pytest
from conftest import REPO_ROOT, free_port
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


@pytest.mark.slow
def test_container_serves_grasps_without_torch() -> None:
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
    port = free_port()
    name = run_script("run", str(port), timeout=180).splitlines()[-1]
    try:
        base = f"http://127.0.0.1:{port}"
        for _ in range(100):
            if httpx.get(base + "/readyz", timeout=2).status_code == 200:
                break
            time.sleep(0.2)
        buffer = io.BytesIO()
        Image.new("RGB", (640, 480), (120, 80, 60)).save(buffer, "JPEG")
        response = httpx.post(
            base + "/grasp",
            files={"image": ("scene.jpg", buffer.getvalue(), "image/jpeg")},
            data={"prompt": "the red mug"},
            timeout=60,
        )
        assert response.status_code == 200, response.text
        assert response.json()["image"] == {"width": 640, "height": 480}
        no_torch = subprocess.run(
            ["podman", "exec", name, "python3", "-c", "import torch"],
            capture_output=True,
            text=True,
        )
        assert no_torch.returncode != 0 and "No module named 'torch'" in no_torch.stderr
        user = subprocess.run(["podman", "exec", name, "id", "-u"], capture_output=True, text=True)
        assert user.stdout.strip() not in ("", "0")
    finally:
        run_script("stop", name, timeout=60)
