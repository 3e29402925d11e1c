"""Unfamiliar objects: random shapes no category owns, called by a novel word, for training only.

An Unseen test prompt names an object the model has never seen beside Seen objects it knows
well; a third or more of the models' Unseen top-1 grasps land on one of those Seen objects
(bench.miss_sites, docs/training.md). What would name the target is elimination: the noun is
unfamiliar, so it is the object none of the familiar names fits. Nothing in training ever
showed that: every training object is of a category the model learns by name (and
`data.novel_names`, which hid real categories under novel words, only taught those
categories' looks). `data.unfamiliar_objects = p` adds, to a share p of generator v2's Seen
scenes, one object of random shape (an irregular blob, a pair of blobs, or either with a
handle), a new one each time so that no look can be learnt for it, named in that scene's
prompts by a word from NOVEL_WORDS; a share of the other Seen scenes asks for a novel word
that is not there (absent), so that an unfamiliar noun does not simply mean "present". Tried
at 4,800 x 16 with p = 0.3 it lowered Unseen (0.333 -> 0.288; docs/training.md, "Unfamiliar
objects"): the scorer learns the blobs' look, not elimination. It stays, off by default, so
that the result can be reproduced.

The shapes are irregular outlines, not the clean geometry of benchmark v1's Unseen
categories; the novel words are disjoint from the generator's vocabulary
(tests/test_novel_names.py), so no Unseen name, synonym or family enters training.

    python -m maskgrasp.data.unfamiliar OUT.png   # a sheet of training scenes with one each
"""

from __future__ import annotations

import math
import re
import sys

import numpy as np

from maskgrasp.data.shapes import HALF_PI, ObjectModel, rounded_rect

UNFAMILIAR = "unfamiliar object"  # the category and, until a scene renames it, its noun
ABSENT_PROBABILITY = 0.4  # of the Seen scenes without one: an absent prompt with a novel word
_PLACEHOLDER = re.compile(rf"(?<![\w-]){re.escape(UNFAMILIAR)}(?![\w-])")


def _blob(rng: np.random.Generator, cx: float, half_length: float, half_width: float) -> np.ndarray:
    """A star-shaped outline: an ellipse whose radius wanders by a few low harmonics."""
    t = np.linspace(0.0, 2 * math.pi, 40, endpoint=False)
    wobble = np.ones_like(t)
    for harmonic in (2, 3, 4, 5):
        wobble += rng.uniform(0.0, 0.09) * np.cos(harmonic * t + rng.uniform(0, 2 * math.pi))
    return np.stack([cx + half_length * np.cos(t) * wobble, half_width * np.sin(t) * wobble], 1)


def _chord(outline: np.ndarray, x: float) -> tuple[float, float] | None:
    """Lowest and highest y where the vertical line at `x` crosses the closed outline."""
    crossings = []
    for (x0, y0), (x1, y1) in zip(outline, np.roll(outline, -1, axis=0), strict=True):
        if (x0 - x) * (x1 - x) < 0:
            crossings.append(y0 + (x - x0) / (x1 - x0) * (y1 - y0))
    return (min(crossings), max(crossings)) if len(crossings) >= 2 else None


def unfamiliar_object(rng: np.random.Generator) -> ObjectModel:
    """One random unfamiliar object, with grasps across its body (and its handle, if any)."""
    model = ObjectModel(UNFAMILIAR, round_shading=bool(rng.random() < 0.4))
    half_length, half_width = rng.uniform(13, 30), rng.uniform(8, 17)
    outlines = [_blob(rng, 0.0, half_length, half_width)]
    if rng.random() < 0.35:  # a second lobe overlapping the first along x
        offset = rng.uniform(0.9, 1.4) * half_length
        outlines.append(_blob(rng, offset, rng.uniform(0.6, 1.0) * half_length, half_width))
    for index, outline in enumerate(outlines):
        model.add(outline, "main" if index == 0 or rng.random() < 0.5 else "accent")
    if rng.random() < 0.3:  # a spot of another colour
        model.add(_blob(rng, 0.0, 0.45 * half_length, 0.4 * half_width), "accent")
    body = np.concatenate(outlines)
    for x in np.linspace(-0.5 * half_length, body[:, 0].max() - 0.5 * half_length, 4):
        chords = [c for outline in outlines if (c := _chord(outline, float(x))) is not None]
        if chords:
            low, high = min(c[0] for c in chords), max(c[1] for c in chords)
            model.grasp_across(float(x), (low + high) / 2, HALF_PI, high - low)
    if rng.random() < 0.45:
        start = float(body[:, 0].max()) - 3.0
        length, width = rng.uniform(22, 40), rng.uniform(7, 11)
        tone = "main" if rng.random() < 0.5 else "accent"
        model.add(rounded_rect(start + length / 2, 0, length, width, 3.5), tone, "handle")
        model.grasps_along(
            (start + 0.35 * length, 0), (start + 0.9 * length, 0), 2, width, "handle"
        )
    return model


def name_unfamiliar(texts: list[str], word: str) -> list[str]:
    """The scene's texts with the unfamiliar object called `word` (one novel word per scene)."""
    return [_PLACEHOLDER.sub(word, text) for text in texts]


if __name__ == "__main__":
    import cv2

    from maskgrasp.data.scene_v2 import generate_scene_v2

    output = sys.argv[1] if len(sys.argv) > 1 else "unfamiliar.png"
    demo = [generate_scene_v2(0, "seen", i, unfamiliar=1.0) for i in range(8)]
    rows = [np.concatenate([s.image for s in demo[r : r + 4]], 1) for r in (0, 4)]
    cv2.imwrite(output, cv2.cvtColor(np.concatenate(rows), cv2.COLOR_RGB2BGR))
    for scene in demo:
        for prompt in scene.prompts:
            print(scene.scene_id[:8], prompt.category, "|", prompt.text)
