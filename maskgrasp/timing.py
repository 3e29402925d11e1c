"""Wall-clock timing of a callable: the one loop every latency figure (the pipeline's warm-up
figure, bench.load's direct model time, bench.compare's model times) is measured with.

    from maskgrasp.timing import median_ms
    median_ms(lambda: pipeline.grasp_network(images, [1], embeddings), repeats=30)
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any


def sample_ms(function: Callable[[], Any], repeats: int, warmup: int = 1) -> list[float]:
    """Milliseconds of each of `repeats` calls, after `warmup` calls that are not counted
    (the first run of a session allocates its buffers)."""
    for _ in range(warmup):
        function()
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        function()
        times.append((time.perf_counter() - started) * 1000.0)
    return times


def median_ms(function: Callable[[], Any], repeats: int, warmup: int = 1) -> float:
    """The median of `sample_ms`."""
    return float(statistics.median(sample_ms(function, repeats, warmup)))
