"""The batching queue of service/engine.py, on the threads' side of the event loop, and the
records a request goes through there (Prepared, Job, Outcome).

Prepared requests are put here by the thread that prepared them (a prepare-pool thread) and
taken by the inference threads themselves, so consecutive model runs never wait for an event
loop round trip (a busy loop, parsing and answering other requests, used to leave the model
idle between runs). The event loop only submits work and settles answers.

`take` forms a batch: the oldest job, then, with a window > 0, every job already waiting and,
while more admitted requests are on their way (`admitted() - staged > 0`: being read or
prepared), whatever arrives within the window, up to `limit` jobs. With a window of 0 every
job runs alone. `staged` counts jobs put here and not yet settled on the loop (`settled`), the
way the admission ticket counts them, so a finished batch is not mistaken for one coming.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import numpy as np

from maskgrasp.geometry import Letterbox
from maskgrasp.pipeline_types import PromptResult, Query
from service import pose
from service.admission import Ticket
from service.parsing import GraspQuery

T = TypeVar("T")


@dataclass
class Outcome:
    width: int
    height: int
    letterbox: Letterbox  # how the picture became the model input (maps the attention back)
    results: list[PromptResult]
    text_cached: list[bool]
    poses: list[list[pose.GraspPose] | None]
    timing_ms: dict[str, float]
    attention: list[np.ndarray | None] = field(default_factory=list)  # [Hf,Wf] per prompt
    batch_size: int = 1
    votes: int = 1  # copies of the input the answer was voted over (maskgrasp.vote)


@dataclass
class Prepared:
    """A request decoded, letterboxed and with its text embeddings: ready for the model."""

    query: Query
    text_cached: list[bool]
    timing_ms: dict[str, float]


@dataclass(eq=False)
class Job:
    """A request on its way through the threads: prepared (or not yet, when alone), queued,
    run, then settled on its event loop."""

    query: GraspQuery
    deadline: float  # time.perf_counter() after which its 504 has been sent
    loop: asyncio.AbstractEventLoop
    future: asyncio.Future[Outcome]
    prepared: Prepared | None = None
    ticket: Ticket | None = None  # held until the threads are done with it
    staged: bool = False  # put in the batch queue (counted there until settled)


# What a thread answers a job with: an Outcome, an error, or None for "timed out, not run".
Answer = Outcome | BaseException | None


class BatchQueue(Generic[T]):
    def __init__(self, window_s: float, limit: int, admitted: Callable[[], int]) -> None:
        self.window_s = window_s
        self.limit = limit if window_s > 0 else 1
        self._admitted = admitted  # read without a lock: an estimate is enough for a window
        self._cond = threading.Condition()
        self._pending: deque[T] = deque()
        self._staged = 0
        self._forming = False  # a thread is collecting a batch's window
        self._closed = False

    @property
    def staged(self) -> int:
        return self._staged

    def waiting(self) -> int:
        """Jobs queued and not yet taken (an estimate: read without the lock)."""
        return len(self._pending)

    def put(self, job: T) -> None:
        """Queue a job; RuntimeError once closed."""
        with self._cond:
            if self._closed:
                raise RuntimeError("the batch queue is closed")
            self._pending.append(job)
            self._staged += 1
            self._cond.notify_all()  # the thread forming a batch, or an idle one

    def settled(self, count: int) -> None:
        """`count` staged jobs have been answered (called from the event loop)."""
        with self._cond:
            self._staged -= count

    def take(self) -> list[T] | None:
        """The next batch (blocks); None once closed and drained. One thread at a time forms a
        batch (the others wait), so concurrent inference threads do not split a window's
        requests between them."""
        with self._cond:
            while not self._pending or self._forming:
                if self._closed and not self._pending:
                    return None
                self._cond.wait()
            batch = [self._pending.popleft()]
            self._forming = True
            try:
                closes = time.monotonic() + self.window_s
                while len(batch) < self.limit:
                    if self._pending:
                        batch.append(self._pending.popleft())
                        continue
                    remaining = closes - time.monotonic()
                    if remaining <= 0 or self._admitted() - self._staged <= 0 or self._closed:
                        break
                    self._cond.wait(remaining)
            finally:
                self._forming = False
                if self._pending or self._closed:
                    self._cond.notify_all()
            return batch

    def close(self) -> None:
        """No more puts; `take` drains what is queued, then returns None."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
