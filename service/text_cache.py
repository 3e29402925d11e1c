"""A bounded, thread-safe LRU cache of text embeddings keyed by the normalised prompt.

Normalisation (strip, collapse whitespace, lowercase) matches the uncased tokenizer, so "The
red mug " and "the  red mug" share one entry. Hits and misses are counted for /metrics and
/v1/model. Used by service.engine (through maskgrasp.pipeline.GraspPipeline.text_embeddings); `python -m pytest tests/test_service_cache.py` exercises it.
"""

from __future__ import annotations

import threading
from collections import OrderedDict

import numpy as np
from numpy.typing import NDArray


def normalise_prompt(prompt: str) -> str:
    return " ".join(prompt.split()).lower()


class TextEmbeddingCache:
    key = staticmethod(normalise_prompt)  # what maskgrasp.pipeline looks prompts up by

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self._entries: OrderedDict[str, NDArray[np.float32]] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(self, key: str) -> NDArray[np.float32] | None:
        with self._lock:
            embedding = self._entries.get(key)
            if embedding is None:
                self.misses += 1
                return None
            self._entries.move_to_end(key)
            self.hits += 1
            return embedding

    def put(self, key: str, embedding: NDArray[np.float32]) -> None:
        if self.capacity <= 0:
            return
        embedding.setflags(write=False)  # shared between requests: nobody may modify it
        with self._lock:
            self._entries[key] = embedding
            self._entries.move_to_end(key)
            while len(self._entries) > self.capacity:
                self._entries.popitem(last=False)

    def __len__(self) -> int:
        return len(self._entries)

    def stats(self) -> dict[str, int]:
        return {
            "size": len(self),
            "capacity": self.capacity,
            "hits": self.hits,
            "misses": self.misses,
        }
