"""bench.load's test frame and prompts, and the model timed outside the service.

`make_test_image` draws the 640×480 JPEG every load figure is measured on; `direct_model_times`
times the shipped model through maskgrasp.pipeline as the service sets it up, and `batch_cost`
its CPU per frame at several batch sizes (python -m bench.load --direct-model / --batch-cost).
"""

from __future__ import annotations

import io
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw

from maskgrasp.timing import median_ms, sample_ms

CACHED_PROMPT = "pick up the red mug by its handle"
COLOURS = ["red", "blue", "green", "yellow", "black", "white", "orange", "purple"]
OBJECTS = ["mug", "box", "bottle", "banana", "bowl", "remote", "ball", "spoon"]


def make_test_image(width: int = 640, height: int = 480, seed: int = 0) -> bytes:
    """A 640×480 JPEG of a few coloured objects on a table, drawn fresh each run."""
    rng = np.random.default_rng(seed)
    image = Image.new("RGB", (width, height), (186, 160, 128))
    draw = ImageDraw.Draw(image)
    palette = [(200, 30, 30), (30, 60, 200), (30, 160, 60), (230, 200, 40), (20, 20, 20)]
    for colour in palette:
        x, y = int(rng.integers(40, width - 140)), int(rng.integers(40, height - 140))
        w, h = int(rng.integers(50, 120)), int(rng.integers(30, 110))
        if rng.random() < 0.5:
            draw.ellipse((x, y, x + w, y + h), fill=colour, outline=(0, 0, 0))
        else:
            draw.rectangle((x, y, x + w, y + h), fill=colour, outline=(0, 0, 0))
    buffer = io.BytesIO()
    image.save(buffer, format="JPEG", quality=90)
    return buffer.getvalue()


def unique_prompt(index: int, nonce: int) -> str:
    """A prompt never seen before by the server's text cache (numbered, run-specific)."""
    colour, thing = COLOURS[index % len(COLOURS)], OBJECTS[(index // len(COLOURS)) % len(OBJECTS)]
    return f"pick up the {colour} {thing} number {nonce + index}"


def direct_model_times(model_dir: Path, repeats: int = 30) -> dict[str, Any]:
    """The shipped model timed outside the service through maskgrasp.pipeline, as the service
    sets it up (default threads, spinning off): batch-1 image encoder + grasp decoder on the
    640×480 test JPEG's frame, its decode + letterbox, and the text stage: a new prompt
    (tokenize + text encoder + pad) and a cached one (the service's embedding cache + pad).
    `model_samples_ms` keeps every model run, so runs before and after the load can be pooled."""
    from maskgrasp.pipeline import GraspPipeline
    from maskgrasp.sessions import SessionSettings
    from service.settings import Settings
    from service.text_cache import TextEmbeddingCache

    settings = Settings.model_validate({})  # env applies too
    threads = settings.resolved_intra_op_threads()
    pipeline = GraspPipeline(model_dir, SessionSettings(intra_op_threads=threads))
    jpeg = make_test_image()
    frame = pipeline.frame_from_bytes(jpeg)
    cache = TextEmbeddingCache(16)
    embeddings, _ = pipeline.text_embeddings([CACHED_PROMPT], cache)
    images = frame.model_input[None]  # [1,3,S,S]
    prompt_numbers = iter(range(10**9))

    def cached_text() -> None:
        found, cached = pipeline.text_embeddings([CACHED_PROMPT], cache)
        assert cached == [True]
        pipeline.pad_text(found)

    def new_text() -> None:
        found, _ = pipeline.text_embeddings([unique_prompt(next(prompt_numbers), 7)])
        pipeline.pad_text(found)

    samples = sample_ms(lambda: pipeline.grasp_network(images, [1], embeddings), repeats)
    return {
        "intra_op_threads": float(threads),
        "provider": pipeline.provider,
        "model_ms": statistics.median(samples),
        "model_samples_ms": samples,
        "decode_ms": median_ms(lambda: pipeline.frame_from_bytes(jpeg), repeats),
        "text_uncached_ms": median_ms(new_text, repeats),
        "text_cached_ms": median_ms(cached_text, repeats),
    }


def batch_cost(model_dir: Path, sizes: tuple[int, ...] = (1, 2, 4, 8), rounds: int = 6) -> dict:
    """Image encoder + decoder per frame at several batch sizes, wall and process CPU ms.

    CPU time per frame says whether a batch is cheaper than batch-1 runs even on a busy
    machine (wall time there mostly measures the other jobs). Rounds interleave the sizes."""
    from maskgrasp.pipeline import GraspPipeline
    from maskgrasp.sessions import SessionSettings
    from service.settings import Settings

    threads = Settings.model_validate({}).resolved_intra_op_threads()
    pipeline = GraspPipeline(model_dir, SessionSettings(intra_op_threads=threads))
    frame = pipeline.frame_from_bytes(make_test_image())
    embedding = pipeline.encode_text([CACHED_PROMPT])
    wall: dict[int, list[float]] = {size: [] for size in sizes}
    cpu: dict[int, list[float]] = {size: [] for size in sizes}
    for index in range(rounds + 1):
        for size in sizes:
            images = np.stack([frame.model_input] * size)  # [B,3,S,S]
            started, cpu_started = time.perf_counter(), time.process_time()
            pipeline.grasp_network(images, [1] * size, embedding * size)
            if index:  # the first round warms up
                wall[size].append((time.perf_counter() - started) * 1000 / size)
                cpu[size].append((time.process_time() - cpu_started) * 1000 / size)
    return {
        str(size): {
            "wall_ms_per_frame": statistics.median(wall[size]),
            "cpu_ms_per_frame": statistics.median(cpu[size]),
        }
        for size in sizes
    }
