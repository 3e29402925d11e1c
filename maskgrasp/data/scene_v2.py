"""Generator v2 (maskgrasp-synth-2.0.0): richer words, closer to what a robot's camera sees.

``generate_scene_v2(seed, split, index)`` (reached through
``maskgrasp.data.scene.generate_scene(..., version="2.0.0")``) returns the same ``Scene`` as
v1, built differently:

* categories: 65 Seen (v1's 28 plus 37 new shape families) and v1's 12 Unseen, with
  synonyms, uses, looks and families (maskgrasp.data.vocabulary); Seen scenes never say an
  Unseen word;
* layout: 1–8 objects spread over the table, heaped in a pile (more overlap allowed) or
  dropped in a bin; later objects lie on earlier ones, never hiding more than 40% (55% in
  piles and bins) of one;
* pixels: a photographic or procedural table (maskgrasp.data.backgrounds), maybe a page
  lying on it, a mild camera tilt with the backdrop beyond the far edge
  (maskgrasp.data.camera), cast shadows and uneven, tinted light (maskgrasp.data.lighting),
  lens blur, shot/read noise;
* prompts: per target a phrase that names it alone: a name or synonym, its use, its look,
  a part it has, or a relation to another object (maskgrasp.data.phrasing); part prompts;
  ~20% absent prompts from the split's own words.

Masks, part masks and feasible grasps follow v1's rules (``maskgrasp.data.scene._feasible``).
Run ``python -m maskgrasp.data.scene_v2 OUT.png`` to render a sheet of scenes.
"""

from __future__ import annotations

import dataclasses
import sys

import cv2
import numpy as np

from maskgrasp.data import phrasing
from maskgrasp.data import prompts as prompt_text
from maskgrasp.data.backgrounds import (
    BIN_NAMES,
    PAPER_PROBABILITY,
    backdrop,
    draw_bin,
    lay_paper,
    table_top,
)
from maskgrasp.data.camera import expose, tilt, view_table, warp_placed
from maskgrasp.data.lighting import light_scene
from maskgrasp.data.novel_names import NOVEL_WORDS
from maskgrasp.data.render import rasterize
from maskgrasp.data.scene import (
    ABSENT_FRACTION,
    GENERATOR_V2,
    SPLIT_CODES,
    Prompt,
    Scene,
    SceneObject,
    _composition_ok,
    _instance_colours,
    scene_id,
    scene_object,
)
from maskgrasp.data.shapes import PlacedObject, place
from maskgrasp.data.unfamiliar import ABSENT_PROBABILITY as UNFAMILIAR_ABSENT_PROBABILITY
from maskgrasp.data.unfamiliar import UNFAMILIAR, name_unfamiliar
from maskgrasp.data.vocabulary import BY_NAME, SEEN, UNSEEN, categories_for

OBJECT_COUNT_WEIGHTS = {1: 0.04, 2: 0.1, 3: 0.2, 4: 0.22, 5: 0.18, 6: 0.14, 7: 0.08, 8: 0.04}
LAYOUT_WEIGHTS = {"spread": 0.55, "pile": 0.25, "bin": 0.2}
MIN_VISIBLE_FRACTION = {"spread": 0.6, "pile": 0.45, "bin": 0.45}
DUPLICATE_PROBABILITY = 0.9
LOOK_ALIKE_PROBABILITY = 0.5
PART_PROMPT_PROBABILITY = 0.45
ON_TOP_PIXELS = 40  # an object lies on another when it hides at least this much of it


def _choose_categories(rng: np.random.Generator, split: str) -> list[str]:
    counts, weights = zip(*OBJECT_COUNT_WEIGHTS.items(), strict=True)
    count = int(rng.choice(counts, p=np.array(weights) / sum(weights)))
    if split == "unseen":
        count = max(count, 2)  # Unseen targets always share the table with Seen distractors
        targets = [str(n) for n in rng.choice(UNSEEN, size=1 + int(count >= 4), replace=False)]
        pool: tuple[str, ...] = SEEN
    else:
        pool = categories_for(split)
        targets = [str(rng.choice(pool))]
    chosen = list(targets)
    room = count - len(chosen) - (1 if split == "unseen" else 0)
    if room >= 2 and rng.random() < DUPLICATE_PROBABILITY or room == 1 and rng.random() < 0.6:
        chosen.append(str(rng.choice(chosen)))
    while len(chosen) < count:
        look_alikes = [
            name
            for name in BY_NAME[str(rng.choice(chosen))].look_alikes
            if name in pool and name not in chosen
        ]
        if look_alikes and rng.random() < LOOK_ALIKE_PROBABILITY:
            chosen.append(str(rng.choice(look_alikes)))
        else:
            chosen.append(str(rng.choice([name for name in pool if name not in chosen])))
    return [chosen[i] for i in rng.permutation(len(chosen))]


def _spot(
    rng: np.random.Generator, layout: str, size: int, pile: np.ndarray, floor: np.ndarray | None
) -> np.ndarray:
    """Where on the flat table an object's centre goes, by layout."""
    if layout == "bin" and floor is not None and rng.random() < 0.8:
        u, v = rng.uniform(0.15, 0.85, size=2)
        top = floor[0] + u * (floor[1] - floor[0])
        bottom = floor[3] + u * (floor[2] - floor[3])
        return top + v * (bottom - top)
    if layout == "pile":
        return np.clip(rng.normal(pile, 40.0), 40, size - 40)
    return rng.uniform(40, size - 40, size=2)


def _place_objects(
    rng: np.random.Generator,
    names: list[str],
    size: int,
    layout: str,
    homography: np.ndarray | None,
    floor: np.ndarray | None,
) -> tuple[list[PlacedObject], list[dict], np.ndarray, np.ndarray, list[set[int]]]:
    """v1's drop-one-by-one placement, through the camera; also who lies on whom."""
    id_map = np.zeros((size, size), np.uint8)
    part_map = np.zeros((size, size), np.uint8)
    placed: list[PlacedObject] = []
    layers: list[dict] = []
    full_areas: list[int] = []
    lies_on: list[set[int]] = []
    visible = np.zeros(len(names) + 1, np.int64)
    pile = rng.uniform(120, size - 120, size=2)
    big_one = rng.integers(len(names)) if rng.random() < 0.3 else -1
    min_visible = MIN_VISIBLE_FRACTION[layout]
    for slot, name in enumerate(names):
        model = BY_NAME[name].build(rng)
        scale = rng.uniform(0.8, 1.15) * (1.4 if slot == big_one else 1.0)
        mirror = bool(rng.random() < 0.5)
        for _ in range(25):
            centre = _spot(rng, layout, size, pile, floor)
            flat = place(model, centre[0], centre[1], rng.uniform(-np.pi, np.pi), scale, mirror)
            candidate = warp_placed(flat, homography)
            layer = rasterize(candidate, size)
            if layer is None:
                continue
            y0, y1, x0, x1 = layer["box"]
            region = id_map[y0:y1, x0:x1]
            covered = np.bincount(region[layer["mask"]], minlength=len(names) + 1)
            object_id = len(placed) + 1
            remaining = visible[1:object_id] - covered[1:object_id]
            if np.any(remaining < min_visible * np.asarray(full_areas, np.int64)):
                continue
            visible[1:object_id] = remaining
            visible[object_id] = int(layer["mask"].sum())
            full_areas.append(visible[object_id])
            lies_on.append({j - 1 for j in range(1, object_id) if covered[j] >= ON_TOP_PIXELS})
            region[layer["mask"]] = object_id
            part_map[y0:y1, x0:x1][layer["mask"]] = layer["part_slots"][layer["mask"]]
            placed.append(candidate)
            layers.append(layer)
            break
    return placed, layers, id_map, part_map, lies_on


def _inside(quad: np.ndarray | None, point: tuple[float, float]) -> bool:
    if quad is None:
        return False
    contour = quad.astype(np.float32).reshape(-1, 1, 2)
    return cv2.pointPolygonTest(contour, (float(point[0]), float(point[1])), False) > 0


def generate_scene_v2(
    seed: int, split: str, index: int, size: int = 416, unfamiliar: float = 0.0
) -> Scene:
    """Scene `index` of the (seed, split) stream of generator v2; deterministic.

    `unfamiliar` > 0 (training only, Seen scenes): with that probability one unfamiliar
    object joins the table, else sometimes an absent prompt asks for one
    (maskgrasp.data.unfamiliar); both are called by one novel word of the scene's own."""
    if unfamiliar and split != "seen":
        raise ValueError("unfamiliar objects are for Seen (training) scenes only")
    rng = np.random.default_rng([seed, SPLIT_CODES[split], index, 2])
    with_unfamiliar = bool(unfamiliar) and rng.random() < unfamiliar
    homography = tilt(rng, size)
    table_kind, top = table_top(rng, size)
    if rng.random() < PAPER_PROBABILITY:
        lay_paper(rng, top)
    layouts, weights = zip(*LAYOUT_WEIGHTS.items(), strict=True)
    layout = str(rng.choice(layouts, p=np.array(weights) / sum(weights)))
    floor = draw_bin(rng, top, rng.uniform(150, size - 150, size=2)) if layout == "bin" else None
    for _ in range(10):
        names = _choose_categories(rng, split)
        if with_unfamiliar:  # in a random slot; on a full table it takes one's place
            slot = int(rng.integers(len(names) + 1))
            if len(names) < max(OBJECT_COUNT_WEIGHTS):
                names.insert(slot, UNFAMILIAR)
            else:
                names[min(slot, len(names) - 1)] = UNFAMILIAR
        placed, layers, id_map, part_map, lies_on = _place_objects(
            rng, names, size, layout, homography, floor
        )
        if _composition_ok(split, [p.model.category for p in placed]):
            break
    if homography is not None and floor is not None:
        floor = cv2.perspectiveTransform(floor.reshape(1, -1, 2), homography)[0]
    seen_table = view_table(top, homography, backdrop(rng, size))
    object_tones = [_instance_colours(rng, p.model.category, BY_NAME) for p in placed]
    lit = light_scene(rng, seen_table, layers, [tones for _, tones in object_tones], id_map)
    image = expose(rng, lit)

    objects: list[SceneObject] = []
    referents: list[phrasing.Referent] = []
    for slot, (candidate, layer) in enumerate(zip(placed, layers, strict=True)):
        obj = scene_object(
            candidate, layer, slot + 1, object_tones[slot][0], id_map, part_map,
            parts_within_feasible=True,
        )  # fmt: skip
        objects.append(obj)
        referents.append(
            phrasing.Referent(
                obj.category, obj.colour, obj.area, obj.centre,
                tuple(layer["part_names"]), _inside(floor, obj.centre), lies_on[slot],
            )
        )  # fmt: skip

    bin_name = str(rng.choice(BIN_NAMES)) if floor is not None else ""
    prompts: list[Prompt] = []
    for i, obj in enumerate(objects):
        if not len(obj.grasps) or (split == "unseen" and obj.category not in UNSEEN):
            continue
        reference = phrasing.refer(rng, i, referents, bin_name)
        if reference is None:
            continue  # its twins cannot be told apart: a distractor
        phrase, kind, reason = reference
        parts = sorted(obj.part_grasps)
        part = str(rng.choice(parts)) if parts and rng.random() < PART_PROMPT_PROBABILITY else None
        text = phrasing.target_prompt(rng, phrase, part)
        prompts.append(Prompt(text, obj.category, i, part, reason, kind))
    present = len(prompts)
    expected = present * ABSENT_FRACTION / (1 - ABSENT_FRACTION) if present else 0.5
    count = int(expected) + int(rng.random() < expected - int(expected))
    for text, category, kind in phrasing.absent_phrases(rng, split, referents, count):
        prompts.append(Prompt(text, category, None, kind=f"absent-{kind}"))
    lacks_one = unfamiliar and UNFAMILIAR not in [o.category for o in objects]
    if lacks_one and rng.random() < UNFAMILIAR_ABSENT_PROBABILITY:
        text = phrasing.target_prompt(rng, UNFAMILIAR, None)
        prompts.append(Prompt(text, UNFAMILIAR, None, kind="absent-name"))
    caption = prompt_text.caption(rng, [(o.colour, o.category) for o in objects], table_kind)
    if bin_name:
        caption = f"{caption[:-1]}, with a {bin_name}."
    if unfamiliar:
        word = NOVEL_WORDS[int(rng.integers(len(NOVEL_WORDS)))]
        caption, *texts = name_unfamiliar([caption, *(p.text for p in prompts)], word)
        prompts = [dataclasses.replace(p, text=t) for p, t in zip(prompts, texts, strict=True)]
    sid = scene_id(seed, split, index, GENERATOR_V2)
    return Scene(sid, image, objects, prompts, caption, table_kind)


if __name__ == "__main__":
    output = sys.argv[1] if len(sys.argv) > 1 else "scenes_v2.png"
    demo = [generate_scene_v2(0, "seen", i) for i in range(8)]
    sheet = np.concatenate(
        [
            np.concatenate([s.image for s in demo[:4]], 1),
            np.concatenate([s.image for s in demo[4:]], 1),
        ]
    )
    cv2.imwrite(output, cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    for scene in demo:
        print(scene.scene_id[:12], scene.caption)
        for prompt in scene.prompts:
            print("   ", prompt.kind, "|", prompt.text, "->", prompt.category, prompt.object_index)
