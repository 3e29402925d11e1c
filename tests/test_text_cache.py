"""Known-value tests of the service's text-embedding cache (service/text_cache.py) and of the
pipeline's use of it (one encoder call per new prompt, hits for repeats), on the tiny model.

    python -m pytest -q tests/test_text_cache.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from maskgrasp.pipeline import GraspPipeline
from maskgrasp.sessions import SessionSettings
from service.text_cache import TextEmbeddingCache, normalise_prompt


def vector(value: float) -> np.ndarray:
    return np.full((3, 4), value, np.float32)


def test_normalisation_matches_the_uncased_tokenizer() -> None:
    assert normalise_prompt("  The  red\tMUG \n") == "the red mug"
    assert TextEmbeddingCache.key("The red mug") == normalise_prompt("the   red mug")


def test_lru_order_counters_and_capacity() -> None:
    cache = TextEmbeddingCache(2)
    cache.put("a", vector(1))
    cache.put("b", vector(2))
    assert cache.get("a") is not None  # a is now the most recent
    cache.put("c", vector(3))  # evicts b, the least recently used
    assert cache.get("b") is None
    assert float(cache.get("a")[0, 0]) == 1.0  # type: ignore[index]
    assert float(cache.get("c")[0, 0]) == 3.0  # type: ignore[index]
    assert cache.stats() == {"size": 2, "capacity": 2, "hits": 3, "misses": 1}
    cache.put("a", vector(9))  # replacing keeps one entry
    assert len(cache) == 2 and float(cache.get("a")[0, 0]) == 9.0  # type: ignore[index]


def test_zero_capacity_stores_nothing_and_entries_are_read_only() -> None:
    empty = TextEmbeddingCache(0)
    empty.put("a", vector(1))
    assert len(empty) == 0 and empty.get("a") is None and empty.stats()["misses"] == 1
    cache = TextEmbeddingCache(4)
    stored = vector(5)
    cache.put("a", stored)
    with pytest.raises(ValueError):
        cache.get("a")[0, 0] = 0.0  # type: ignore[index]


def test_pipeline_encodes_each_new_prompt_once(tiny_model_dir: Path) -> None:
    pipeline = GraspPipeline(tiny_model_dir, SessionSettings(intra_op_threads=1))
    cache = TextEmbeddingCache(8)
    prompts = ["the red mug", "The  red mug", "a bowl", "the red mug"]
    embeddings, cached = pipeline.text_embeddings(prompts, cache)
    assert cached == [False, False, False, False]  # all new in this call (one encoder run)
    assert len(cache) == 2
    again, cached_again = pipeline.text_embeddings(["THE RED MUG", "a  bowl"], cache)
    assert cached_again == [True, True]
    np.testing.assert_array_equal(again[0], embeddings[0])
    np.testing.assert_array_equal(embeddings[0], embeddings[1])
    direct = pipeline.encode_text(["the red mug"])[0]
    np.testing.assert_allclose(again[0], direct, atol=1e-6)
