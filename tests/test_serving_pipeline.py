"""Camera frames served exactly as trained, and dynamic batching that does not change answers.

On real parts: the shipped models/default, a real Engine (its prepare stage and batching queue
on a real asyncio loop), a real uvicorn server, real JPEG / PNG bytes, and a Grasp-Anything
folder written by the generator and read by the training dataset.

    python -m pytest -q tests/test_serving_pipeline.py
"""

from __future__ import annotations

import asyncio
import io
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
from conftest import REPO_ROOT, start_server
from PIL import Image

from bench.load import make_test_image
from maskgrasp import imageio
from maskgrasp.data.dataset import GraspAnythingDataset
from maskgrasp.data.items import make_item
from maskgrasp.geometry import FRAME
from maskgrasp.pipeline import GraspPipeline, Query, RequestOptions
from service.engine import Engine, Outcome
from service.metrics import ServiceMetrics
from service.parsing import GraspQuery
from service.settings import Settings

PROMPTS = [
    "pick up the red mug by its handle",
    "give me the blue box",
    "the green bottle",
    "grab the yellow banana",
    "the black remote on the left",
    "hand me the white bowl",
]


def camera_frame_folder(root: Path) -> tuple[Path, bytes]:
    """One generated scene turned into a 640×480 camera frame (padded with its border colour),
    stored as a quality-90 JPEG in the Grasp-Anything layout, masks padded alike."""
    folder = root / "frames"
    subprocess.run(
        [sys.executable, "-m", "maskgrasp.data.synth", "--out", str(folder)]
        + ["--scenes", "1", "--seed", "77", "--split", "seen"],
        check=True,
        cwd=REPO_ROOT,
        capture_output=True,
    )
    (image_path,) = (folder / "image").glob("*.jpg")
    scene = imageio.read_image(image_path)
    height, width = scene.shape[:2]
    frame = np.empty((480, 640, 3), np.uint8)
    frame[:] = scene[0, 0]
    frame[:height, :width] = scene
    buffer = io.BytesIO()
    Image.fromarray(frame).save(buffer, "JPEG", quality=90)
    data = buffer.getvalue()
    image_path.write_bytes(data)
    for mask_path in [*(folder / "mask").glob("*.npy"), *(folder / "part_mask").glob("*.npy")]:
        mask = np.load(mask_path)
        padded = np.zeros((480, 640), mask.dtype)
        padded[:height, :width] = mask
        np.save(mask_path, padded)
    return folder, data


def loaded_engine(model_dir: Path, **settings: object) -> Engine:
    engine = Engine(
        Settings(model_dir=model_dir, warmup_runs=1, intra_op_threads=1, **settings),  # type: ignore[arg-type]
        ServiceMetrics(),
    )
    engine.load()
    assert engine.ready, engine.reason
    return engine


def test_camera_jpeg_reaches_the_model_exactly_as_in_training(
    default_model_dir: Path, tmp_path: Path
) -> None:
    """The same JPEG bytes: the service's model input equals the training pipeline's for the
    card's fit (a 640×480 frame: 224 × 320, the shorter side at S) and prefilter, bit for bit
    (no reduced-scale decode, one decoder, one resampling)."""
    folder, data = camera_frame_folder(tmp_path)
    dataset = GraspAnythingDataset(folder)
    raw = dataset.raw(0)
    assert raw.image.shape == (480, 640, 3)
    engine = loaded_engine(default_model_dir)
    query = engine.prepare(
        GraspQuery(image_bytes=data, prompts=[raw.prompt], multi=False, top_k=5)
    ).query
    assert engine.pipeline is not None
    card = engine.pipeline.card
    trained = make_item(raw, card.input_size, resize=card.resize, antialias=card.antialias)
    trained = trained["image"].numpy()
    served = query.frame.model_input
    assert card.resize == FRAME and served.shape == (3, 224, 320)
    assert card.antialias > 0  # the shipped model is served prefiltered
    assert served.dtype == trained.dtype and served.shape == trained.shape
    np.testing.assert_array_equal(served, trained)
    assert (query.frame.width, query.frame.height) == (640, 480)
    engine.shutdown()


def test_jpeg_and_png_of_its_decode_give_identical_answers(default_model_dir: Path) -> None:
    jpeg = make_test_image(640, 480, seed=5)
    buffer = io.BytesIO()
    Image.fromarray(imageio.decode(jpeg)).save(buffer, "PNG")
    png = buffer.getvalue()
    with (
        start_server(default_model_dir, env={"MASKGRASP_BATCH_WINDOW_MS": "0"}) as server,
        server.client() as http,
    ):
        answers = []
        for data, kind in ((jpeg, "image/jpeg"), (png, "image/png")):
            response = http.post(
                "/grasp",
                files=[("image", ("frame", data, kind))],
                data={"prompt": PROMPTS, "top_k": "5"},
            )
            assert response.status_code == 200, response.text[:300]
            answers.append(response.json())
    first, second = answers
    assert first["image"] == second["image"] == {"width": 640, "height": 480}
    for one, other in zip(first["results"], second["results"], strict=True):
        assert one["presence"] == other["presence"]
        assert [g["center"] for g in one["grasps"]] == [g["center"] for g in other["grasps"]]
        assert [g["angle_rad"] for g in one["grasps"]] == [g["angle_rad"] for g in other["grasps"]]
        assert [g["width"] for g in one["grasps"]] == [g["width"] for g in other["grasps"]]


def test_frames_of_every_shape_in_one_batch_answer_as_alone(default_model_dir: Path) -> None:
    """A landscape and a portrait camera frame and a square picture in one pipeline run:
    each reaches the model at its own input shape (shorter side at S) and gets the answer
    it gets alone; the attention map covers each frame's own input grid."""
    pipeline = GraspPipeline(default_model_dir)
    pictures = [
        imageio.decode(make_test_image(width, height, seed=seed))
        for seed, (width, height) in enumerate(((640, 480), (480, 640), (416, 416), (640, 480)))
    ]
    frames = [pipeline.prepare(picture) for picture in pictures]
    assert [frame.model_input.shape for frame in frames] == [
        (3, 224, 320),
        (3, 320, 224),
        (3, 224, 224),
        (3, 224, 320),
    ]
    options = RequestOptions(top_k=3)
    prompts = [PROMPTS[:2], PROMPTS[2:3], PROMPTS[3:6], PROMPTS[1:2]]
    together, _ = pipeline.run(
        [Query(frame, list(texts), options) for frame, texts in zip(frames, prompts, strict=True)]
    )
    for frame, texts, answers in zip(frames, prompts, together, strict=True):
        (alone,), _ = pipeline.run([Query(frame, list(texts), options)])
        for one, other in zip(answers, alone, strict=True):
            np.testing.assert_allclose(one.grasps, other.grasps, atol=1e-3)
            assert abs(one.presence - other.presence) < 1e-5
            assert one.attention is not None
            assert one.attention.shape == (
                frame.model_input.shape[1] // 4,
                frame.model_input.shape[2] // 4,
            )


def top1(outcome: Outcome) -> list[tuple[bool, list[float] | None]]:
    return [
        (result.found, result.grasps[0].tolist() if len(result.grasps) else None)
        for result in outcome.results
    ]


def same_top1(
    first: tuple[bool, list[float] | None], second: tuple[bool, list[float] | None]
) -> bool:
    if first[0] != second[0] or (first[1] is None) != (second[1] is None):
        return False
    return first[1] is None or bool(np.allclose(first[1], second[1], atol=1e-2))


def test_batched_answers_agree_with_answers_alone(default_model_dir: Path) -> None:
    """The same requests alone and in batches (8 concurrent, a wide window so they do batch)
    agree on the top-1 grasp for >= 99.5% of them."""
    engine = loaded_engine(
        default_model_dir, presence_threshold=0.0, batch_window_ms=200.0, max_queued_requests=16
    )
    images = [make_test_image(640, 480, seed=seed) for seed in range(25)]
    queries = [
        GraspQuery(
            image_bytes=images[index % len(images)],
            prompts=[PROMPTS[index % len(PROMPTS)], PROMPTS[(index * 5 + 1) % len(PROMPTS)]][
                : 1 + index % 2
            ],
            multi=True,
            top_k=3,
        )
        for index in range(200)
    ]

    async def alone() -> list[Outcome]:
        return [await engine.run(query, time.perf_counter(), None) for query in queries]

    async def batched() -> list[Outcome]:
        outcomes: list[Outcome] = []
        for start in range(0, len(queries), 8):
            wave = queries[start : start + 8]
            outcomes += await asyncio.gather(
                *(engine.run(query, time.perf_counter(), None) for query in wave)
            )
        return outcomes

    lone = asyncio.run(alone())
    together = asyncio.run(batched())
    engine.shutdown()
    assert all(outcome.batch_size == 1 for outcome in lone)
    sizes = [outcome.batch_size for outcome in together]
    assert sum(size > 1 for size in sizes) >= 0.9 * len(sizes), sizes
    answers = [
        (a, b)
        for one, many in zip(lone, together, strict=True)
        for a, b in zip(top1(one), top1(many), strict=True)
    ]
    agree = sum(same_top1(a, b) for a, b in answers)
    assert agree >= 0.995 * len(answers), f"{agree}/{len(answers)} agree"


def test_model_route_names_the_execution_provider(default_model_dir: Path) -> None:
    with start_server(default_model_dir, env={"MASKGRASP_PROVIDERS": "cuda,cpu"}) as server:
        described = httpx.get(server.base_url + "/v1/model", timeout=10).json()
    runtime = described["service"]["runtime"]
    # onnxruntime here has no CUDA: the service falls back to CPU and says so.
    assert runtime["execution_provider"] == "CPUExecutionProvider"
    assert runtime["batch_window_ms"] == 0.0 and runtime["max_batch_size"] == 8
    assert described["card"]["card_format"] == 1


def test_model_input_lookup_equals_training_normalisation() -> None:
    """The service's uint8 lookup (maskgrasp.preprocess.normalise_uint8) gives training's
    `normalise(warp_image(...))` bit for bit, on every uint8 value and odd picture sizes."""
    from maskgrasp.geometry import Letterbox
    from maskgrasp.preprocess import letterbox_matrix, model_input, normalise, warp_image

    mean = np.array([0.485, 0.456, 0.406], np.float32)
    std = np.array([0.229, 0.224, 0.225], np.float32)
    rng = np.random.default_rng(3)
    every_value = np.arange(256 * 3, dtype=np.int64).reshape(16, 16, 3) % 256
    pictures = [every_value.astype(np.uint8)] + [
        rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
        for height, width in ((480, 640), (31, 517), (224, 224))
    ]
    for picture in pictures:
        served, box = model_input(picture, 224, mean, std)
        height, width = picture.shape[:2]
        assert box == Letterbox.fit(width, height, 224)
        pixels = warp_image(picture, letterbox_matrix(box, width, height), 224)
        trained = normalise(pixels, mean, std)
        assert served.dtype == trained.dtype == np.float32
        np.testing.assert_array_equal(served[0], trained)
        # A frame fit differs only in the input's extent: a square picture gets the same input.
        framed, frame_box = model_input(picture, 224, mean, std, FRAME)
        assert framed.shape == (1, 3, frame_box.input_height, frame_box.input_width)
        if height == width:
            np.testing.assert_array_equal(framed, served)
