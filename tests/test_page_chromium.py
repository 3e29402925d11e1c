"""The demo page in a real headless Chromium against a real service on loopback.

Starts ``python -m service`` on the shipped model (conftest.start_server), opens ``GET /`` in
Debian's chromium through chromedriver (selenium), uploads a real PNG file, types a prompt,
submits, and checks that the grasps are listed, drawn on the canvas and shown as JSON, and
that the page loaded nothing from outside the service. Fails (never skips) when chromium,
chromedriver or selenium is missing: ``apt-get install -y chromium chromium-driver`` and
``pip install selenium``. Run with ``pytest tests/test_page_chromium.py``.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image, ImageDraw

from tests.conftest import LiveServer, start_server

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-quic",
    "--no-first-run",
    "--disable-dev-shm-usage",
    "--window-size=1280,1800",
]
WAIT_S = 60.0
BEST_JAW_RGB = (255, 40, 40)  # app.js COLOURS.bestJaw


def _binary(name: str, candidates: tuple[str, ...]) -> str:
    for candidate in candidates:
        found = shutil.which(candidate)
        if found:
            return found
    raise AssertionError(
        f"{name} is missing: apt-get install -y chromium chromium-driver (looked for {candidates})"
    )


@pytest.fixture(scope="module")
def page_server(
    default_model_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[LiveServer]:
    # Presence threshold 0: the page must draw grasps whatever the model thinks of the scene.
    with start_server(
        default_model_dir,
        env={"MASKGRASP_PRESENCE_THRESHOLD": "0"},
        log_dir=tmp_path_factory.mktemp("page_server_logs"),
    ) as server:
        yield server


@pytest.fixture()
def browser() -> Iterator[Any]:
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    chromium = _binary("chromium", ("chromium", "chromium-browser"))
    chromedriver = _binary("chromedriver", ("chromedriver",))
    profile = tempfile.mkdtemp(prefix="maskgrasp-chromium-")
    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={profile}")
    options.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
    driver = webdriver.Chrome(options=options, service=Service(chromedriver))
    driver.set_page_load_timeout(WAIT_S)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def _scene_png(path: Path) -> Path:
    """A table with a few coloured objects, saved as a real PNG file."""
    image = Image.new("RGB", (480, 360), (196, 178, 150))
    draw = ImageDraw.Draw(image)
    draw.ellipse((60, 80, 170, 190), fill=(200, 30, 30))
    draw.rectangle((250, 60, 300, 260), fill=(30, 90, 200))
    draw.polygon([(340, 300), (440, 220), (460, 320)], fill=(40, 160, 60))
    image.save(path)
    return path


def _canvas_counts(driver: Any) -> dict[str, int]:
    script = """
      const canvas = document.getElementById("result-canvas");
      const pixels = canvas.getContext("2d").getImageData(0, 0, canvas.width, canvas.height).data;
      let bestJaw = 0;
      for (let i = 0; i < pixels.length; i += 4) {
        if (pixels[i] === 255 && pixels[i + 1] === 40 && pixels[i + 2] === 40) bestJaw += 1;
      }
      return {width: canvas.width, height: canvas.height, bestJaw: bestJaw};
    """
    return dict(driver.execute_script(script))


def _requested_urls(driver: Any) -> list[str]:
    urls = []
    for entry in driver.get_log("performance"):
        message = json.loads(entry["message"])["message"]
        if message.get("method") == "Network.requestWillBeSent":
            urls.append(message["params"]["request"]["url"])
    return urls


def test_page_uploads_image_and_draws_grasps(
    page_server: LiveServer, browser: Any, tmp_path: Path
) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    image_path = _scene_png(tmp_path / "scene.png")
    browser.get(page_server.base_url + "/")
    assert "maskgrasp" in browser.title
    submit = browser.find_element(By.ID, "submit-button")
    assert not submit.is_enabled()  # nothing picked yet

    browser.find_element(By.ID, "image-input").send_keys(str(image_path))
    browser.find_element(By.ID, "prompt-input").send_keys("pick up the red ball")
    WebDriverWait(browser, WAIT_S).until(lambda driver: submit.is_enabled())
    before = _canvas_counts(browser)
    assert (before["width"], before["height"]) == (480, 360)  # the picked image, full size
    assert before["bestJaw"] == 0  # the scene has no pure (255, 40, 40) pixels of its own
    submit.click()

    WebDriverWait(browser, WAIT_S).until(
        lambda driver: (
            driver.find_elements(By.CSS_SELECTOR, "#grasp-list li")
            or driver.find_element(By.ID, "error").is_displayed()
        )
    )
    error = browser.find_element(By.ID, "error")
    assert not error.is_displayed(), f"the page shows an error: {error.text}\n{page_server.log()}"

    items = browser.find_elements(By.CSS_SELECTOR, "#grasp-list li")
    assert len(items) >= 1
    assert items[0].get_attribute("data-rank") == "1" and "score" in items[0].text
    shown = json.loads(browser.find_element(By.ID, "json-output").text)
    answer = shown["results"][0] if "results" in shown else shown
    assert answer["prompt"] == "pick up the red ball"
    assert len(answer["grasps"]) == len(items)
    assert (shown["image"]["width"], shown["image"]["height"]) == (480, 360)

    after = _canvas_counts(browser)
    assert after["bestJaw"] > 20, f"rank 1's jaws are not drawn on the canvas: {after}"

    urls = _requested_urls(browser)
    assert any(url.endswith("/grasp") for url in urls)
    # Network requests only (chrome:// pages of the browser itself are not the page's doing).
    outside = [
        url
        for url in urls
        if url.startswith(("http:", "https:", "ws:", "wss:"))
        and not url.startswith(page_server.base_url + "/")
    ]
    assert not outside, f"the page fetched resources from outside the service: {outside}"
    console_errors = [entry for entry in browser.get_log("browser") if entry["level"] == "SEVERE"]
    assert not console_errors, console_errors


def test_page_sends_depth_and_shows_poses_and_attention(
    page_server: LiveServer, browser: Any, tmp_path: Path
) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    depth_path = tmp_path / "depth.png"
    Image.fromarray(np.full((360, 480), 650, dtype=np.uint16)).save(depth_path)  # 0.65 m plane
    browser.get(page_server.base_url + "/")
    browser.find_element(By.ID, "image-input").send_keys(str(_scene_png(tmp_path / "scene.png")))
    browser.find_element(By.ID, "prompt-input").send_keys("the blue box")
    browser.find_element(By.CSS_SELECTOR, "#depth-options summary").click()
    browser.find_element(By.ID, "depth-input").send_keys(str(depth_path))
    for name, value in (("fx", "500"), ("fy", "500"), ("cx", "239.5"), ("cy", "179.5")):
        browser.find_element(By.ID, f"{name}-input").send_keys(value)
    browser.find_element(By.ID, "attention-input").click()
    submit = browser.find_element(By.ID, "submit-button")
    WebDriverWait(browser, WAIT_S).until(lambda driver: submit.is_enabled())
    submit.click()

    picture = browser.find_element(By.ID, "attention-image")
    WebDriverWait(browser, WAIT_S).until(
        lambda driver: (
            driver.execute_script(
                "const p = document.getElementById('attention-image'); return p.complete && p.naturalWidth;"
            )
            or driver.find_element(By.ID, "error").is_displayed()
        )
    )
    error = browser.find_element(By.ID, "error")
    assert not error.is_displayed(), f"the page shows an error: {error.text}\n{page_server.log()}"
    assert browser.execute_script("return arguments[0].naturalWidth;", picture) == 480
    poses = browser.find_elements(By.CSS_SELECTOR, "#grasp-list li .pose")
    assert poses and all("camera frame" in pose.text for pose in poses), [p.text for p in poses]
    shown = json.loads(browser.find_element(By.ID, "json-output").text)
    assert shown["grasps"][0]["pose"]["position"]["z"] == pytest.approx(0.65)


def test_page_shows_the_service_error_shape(
    page_server: LiveServer, browser: Any, tmp_path: Path
) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    browser.get(page_server.base_url + "/")
    browser.find_element(By.ID, "image-input").send_keys(str(_scene_png(tmp_path / "scene.png")))
    browser.find_element(By.ID, "prompt-input").send_keys("grab it")
    submit = browser.find_element(By.ID, "submit-button")
    WebDriverWait(browser, WAIT_S).until(lambda driver: submit.is_enabled())
    # A control character passes the browser's checks but not the service's validation: the page
    # must show the service's JSON error instead of failing silently or drawing stale grasps.
    browser.execute_script("document.getElementById('prompt-input').value = 'grab \\u0007 it';")
    submit.click()
    error = browser.find_element(By.ID, "error")
    WebDriverWait(browser, WAIT_S).until(lambda driver: error.is_displayed())
    assert "422" in error.text and "validation_error" in error.text
    assert not browser.find_elements(By.CSS_SELECTOR, "#grasp-list li")


def test_page_and_assets_are_served_with_a_self_only_policy(page_server: LiveServer) -> None:
    with page_server.client() as client:
        page = client.get("/")
        script = client.get("/static/app.js")
        style = client.get("/static/style.css")
        missing = client.get("/static/secrets.txt")
        traversal = client.get("/static/..%2Fpose.py")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    policy = page.headers["content-security-policy"]
    assert "default-src 'self'" in policy and "connect-src 'self'" in policy
    assert script.status_code == 200 and "javascript" in script.headers["content-type"]
    assert style.status_code == 200 and style.headers["content-type"].startswith("text/css")
    for text in (page.text, script.text, style.text):
        assert "http://" not in text and "https://" not in text  # nothing fetched from outside
    for response in (missing, traversal):
        assert response.status_code == 404
        assert set(response.json()["error"]) == {"code", "message"}
