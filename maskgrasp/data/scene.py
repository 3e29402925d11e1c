"""Synthetic tabletop scenes: object placement, rendering, grasp feasibility and prompts.

``generate_scene(seed, split, index)`` renders one 416×416 scene deterministically from
(seed, split, index): 1–6 objects on a procedural table, visible instance and part masks,
the grasps that stay feasible once objects overlap (centre on the visible object or part, no
object on top of the rectangle, no finger landing on a neighbour), and the prompts: one per
target object (whole-object or part, with a colour, size or position attribute when another
object of the same category is in the scene) plus ~20% prompts naming an absent category.

Writing scenes to disk is maskgrasp.data.synth; this module keeps everything in memory, which
is what on-the-fly training uses. Run ``python -m maskgrasp.data.scene OUT.png`` to render one.
"""

from __future__ import annotations

import hashlib
import math
import sys
from dataclasses import dataclass, field

import cv2
import numpy as np

from maskgrasp.data import prompts as prompt_text
from maskgrasp.data.categories import (
    BY_NAME,
    COLOURS,
    SEEN_CATEGORIES,
    TONES,
    UNSEEN_CATEGORIES,
    categories_for,
)
from maskgrasp.data.render import background, composite_objects, rasterize
from maskgrasp.data.shapes import PlacedObject, place
from maskgrasp.geometry import corners

GENERATOR_V1 = "maskgrasp-synth-1.1.0"  # benchmark v1: frozen (tests/test_data_frozen.py)
GENERATOR_V2 = "maskgrasp-synth-2.0.0"  # maskgrasp.data.scene_v2
GENERATORS = (GENERATOR_V1, GENERATOR_V2)
GENERATOR_VERSION = GENERATOR_V2  # what generate_scene renders when no version is given
IMAGE_SIZE = 416
SPLIT_CODES = {"seen": 1, "unseen": 2, "all": 3}
OBJECT_COUNT_WEIGHTS = {1: 0.05, 2: 0.15, 3: 0.25, 4: 0.24, 5: 0.18, 6: 0.13}
MIN_VISIBLE_FRACTION = 0.6
DUPLICATE_PROBABILITY = 0.85
LOOK_ALIKE_PROBABILITY = 0.5
PART_PROMPT_PROBABILITY = 0.5
ABSENT_FRACTION = 0.2
# Parts too vague to name in a prompt ("by its body"): their grasps count for the object only.
UNNAMED_PARTS = ("body",)


@dataclass
class SceneObject:
    category: str
    colour: str
    mask: np.ndarray  # bool [H, W], visible pixels
    grasps: np.ndarray  # float64 [N, 5], feasible grasps, our convention
    part_masks: dict[str, np.ndarray] = field(default_factory=dict)  # graspable, nameable parts
    part_grasps: dict[str, np.ndarray] = field(default_factory=dict)
    area: int = 0
    centre: tuple[float, float] = (0.0, 0.0)


@dataclass
class Prompt:
    text: str
    category: str
    object_index: int | None  # None when the named object is absent
    part: str | None = None
    disambiguation: str | None = None  # colour, size or position when it is needed
    kind: str = ""  # v2 only: how the target is referred to (name, synonym, use, look, ...)


@dataclass
class Scene:
    scene_id: str
    image: np.ndarray  # uint8 [H, W, 3] RGB
    objects: list[SceneObject]
    prompts: list[Prompt]
    caption: str
    table: str


def generator_version(version: str | None = None) -> str:
    """The full version string for "1.1.0", "maskgrasp-synth-1.1.0", ... (None: the default)."""
    if version is None:
        return GENERATOR_VERSION
    for full in GENERATORS:
        if version in (full, full.removeprefix("maskgrasp-synth-")):
            return full
    known = ", ".join(full.removeprefix("maskgrasp-synth-") for full in GENERATORS)
    raise ValueError(f"unknown generator version {version!r} (known: {known})")


def scene_id(seed: int, split: str, index: int, version: str | None = None) -> str:
    """64 hex characters, like Grasp-Anything's ids, derived from what made the scene."""
    text = f"{generator_version(version)}/{seed}/{split}/{index}"
    return hashlib.sha256(text.encode()).hexdigest()


def _choose_categories(rng: np.random.Generator, split: str) -> list[str]:
    counts, weights = zip(*OBJECT_COUNT_WEIGHTS.items(), strict=True)
    count = int(rng.choice(counts, p=np.array(weights) / sum(weights)))
    if split == "unseen":
        # Unseen targets always share the table with Seen distractors.
        count = max(count, 2)
        targets = list(rng.choice(UNSEEN_CATEGORIES, size=1 + int(count >= 4), replace=False))
        pool: tuple[str, ...] = SEEN_CATEGORIES
    else:
        pool = categories_for(split)
        targets = [str(rng.choice(pool))]
    chosen = [str(name) for name in targets]
    # In unseen scenes a twin may not take the last place, which belongs to a Seen distractor.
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
    order = rng.permutation(len(chosen))
    return [chosen[i] for i in order]


def _instance_colours(
    rng: np.random.Generator, category: str, by_name: dict | None = None
) -> tuple[str, dict[str, tuple]]:
    palette = (by_name or BY_NAME)[category].colours
    main = str(rng.choice(palette))
    accent = str(rng.choice([name for name in COLOURS if name != main]))
    # Mostly brightness, little hue: a "grey" mug must still look grey.
    jitter = rng.uniform(-15, 15) + rng.uniform(-6, 6, size=3)

    def jittered(rgb: tuple[int, int, int]) -> tuple[float, float, float]:
        red, green, blue = (float(np.clip(c + j, 0, 255)) for c, j in zip(rgb, jitter, strict=True))
        return red, green, blue

    tones = {name: jittered(rgb) for name, rgb in TONES.items()}
    tones["main"] = jittered(COLOURS[main])
    tones["accent"] = jittered(COLOURS[accent])
    return main, tones


def _feasible(
    grasps: np.ndarray, object_id: int, id_map: np.ndarray, target: np.ndarray
) -> np.ndarray:
    """Which grasps a parallel gripper could execute once the scene is assembled."""
    if len(grasps) == 0:
        return np.zeros(0, dtype=bool)
    size = id_map.shape[0]
    rect = corners(grasps)  # [N, 4, 2]
    keep = np.ones(len(grasps), dtype=bool)
    # Continuous pixel coordinates: the pixel holding point (x, y) is (floor(x), floor(y)).
    centre_col = np.floor(grasps[:, 0]).astype(int)
    centre_row = np.floor(grasps[:, 1]).astype(int)
    inside = (centre_col >= 0) & (centre_col < size) & (centre_row >= 0) & (centre_row < size)
    keep &= inside
    keep[inside] &= target[centre_row[inside], centre_col[inside]]
    # 5×3 grid over the rectangle: nothing may lie on top of the grasped material...
    u = np.linspace(0.1, 0.9, 5)[None, :, None, None]
    v = np.linspace(0.2, 0.8, 3)[None, None, :, None]
    top_edge = rect[:, None, None, 0] + u * (rect[:, None, None, 1] - rect[:, None, None, 0])
    bottom_edge = rect[:, None, None, 3] + u * (rect[:, None, None, 2] - rect[:, None, None, 3])
    grid = top_edge + v * (bottom_edge - top_edge)  # [N, 5, 3, 2]
    # ...and each finger (edges 1→2 and 3→0) must land on free table or this object.
    t = np.linspace(0.0, 1.0, 4)[None, :, None]
    fingers = np.concatenate(
        [
            rect[:, None, 1] + t * (rect[:, None, 2] - rect[:, None, 1]),
            rect[:, None, 3] + t * (rect[:, None, 0] - rect[:, None, 3]),
        ],
        axis=1,
    )  # [N, 8, 2]
    for index in np.nonzero(keep)[0]:
        points = np.floor(grid[index].reshape(-1, 2)).astype(int)
        points = np.clip(points, 0, size - 1)
        if np.mean(id_map[points[:, 1], points[:, 0]] > object_id) > 0.15:
            keep[index] = False
            continue
        finger = np.floor(fingers[index]).astype(int)
        if np.any((finger < 0) | (finger >= size)):
            keep[index] = False
            continue
        labels = id_map[finger[:, 1], finger[:, 0]]
        if np.any((labels != 0) & (labels != object_id)):
            keep[index] = False
    return keep


def scene_object(
    candidate: PlacedObject,
    layer: dict,
    object_id: int,
    colour: str,
    id_map: np.ndarray,
    part_map: np.ndarray,
    parts_within_feasible: bool = False,
) -> SceneObject:
    """One placed object as labelled: its visible mask, the grasps a gripper could execute
    there, its centre and area, and each named part's mask and grasps. Generator 2 keeps a
    part's grasps among the object's feasible ones (`parts_within_feasible`); generator 1,
    frozen, checked the part's region alone."""
    mask = id_map == object_id
    keep = _feasible(candidate.grasps, object_id, id_map, mask)
    obj = SceneObject(candidate.model.category, colour, mask, candidate.grasps[keep])
    obj.area = int(mask.sum())
    rows, cols = np.nonzero(mask)
    obj.centre = (float(cols.mean()), float(rows.mean())) if obj.area else (0.0, 0.0)
    for part_slot, part in enumerate(layer["part_names"], start=1):
        if part in UNNAMED_PARTS:
            continue
        part_mask = mask & (part_map == part_slot)
        on_part = np.array([name == part for name in candidate.grasp_parts], dtype=bool)
        if parts_within_feasible:
            on_part &= keep
        part_keep = on_part & _feasible(candidate.grasps, object_id, id_map, part_mask)
        if part_keep.any():
            obj.part_masks[part] = part_mask
            obj.part_grasps[part] = candidate.grasps[part_keep]
    return obj


def _place_objects(
    rng: np.random.Generator, names: list[str], size: int
) -> tuple[list[PlacedObject], list[dict], np.ndarray, np.ndarray]:
    """Drop objects one by one; later ones lie on top, never hiding >40% of an earlier one."""
    id_map = np.zeros((size, size), np.uint8)
    part_map = np.zeros((size, size), np.uint8)
    placed: list[PlacedObject] = []
    layers: list[dict] = []
    full_areas: list[int] = []
    visible = np.zeros(len(names) + 1, np.int64)
    big_one = rng.integers(len(names)) if rng.random() < 0.3 else -1
    for slot, name in enumerate(names):
        model = BY_NAME[name].build(rng)
        scale = rng.uniform(0.85, 1.15) * (1.45 if slot == big_one else 1.0)
        mirror = bool(rng.random() < 0.5)
        for _ in range(25):
            angle = rng.uniform(-math.pi, math.pi)
            centre = rng.uniform(40, size - 40, size=2)
            candidate = place(model, centre[0], centre[1], angle, scale, mirror)
            layer = rasterize(candidate, size)
            if layer is None:
                continue
            y0, y1, x0, x1 = layer["box"]
            region = id_map[y0:y1, x0:x1]
            covered = np.bincount(region[layer["mask"]], minlength=len(names) + 1)
            object_id = len(placed) + 1
            remaining = visible[1:object_id] - covered[1:object_id]
            if np.any(remaining < MIN_VISIBLE_FRACTION * np.asarray(full_areas, np.int64)):
                continue
            visible[1:object_id] = remaining
            visible[object_id] = int(layer["mask"].sum())
            full_areas.append(visible[object_id])
            region[layer["mask"]] = object_id
            part_map[y0:y1, x0:x1][layer["mask"]] = layer["part_slots"][layer["mask"]]
            placed.append(candidate)
            layers.append(layer)
            break
    return placed, layers, id_map, part_map


def _position_words(objects: list[SceneObject], first: int, second: int) -> tuple[str, str] | None:
    (x1, y1), (x2, y2) = objects[first].centre, objects[second].centre
    if abs(x1 - x2) >= abs(y1 - y2) and abs(x1 - x2) > 40:
        return ("on the left", "on the right") if x1 < x2 else ("on the right", "on the left")
    if abs(y1 - y2) > 40:
        return ("at the top", "at the bottom") if y1 < y2 else ("at the bottom", "at the top")
    return None


def _target_phrases(
    rng: np.random.Generator, objects: list[SceneObject], targets: list[int]
) -> dict[int, tuple[str, str | None]]:
    """Noun phrase per target ("red mug", "mug on the left") and why an attribute was needed."""
    phrases: dict[int, tuple[str, str | None]] = {}
    for index in targets:
        obj = objects[index]
        twins = [
            j for j, other in enumerate(objects) if j != index and other.category == obj.category
        ]
        if not twins:
            colourful = rng.random() < 0.2
            phrases[index] = (f"{obj.colour} {obj.category}" if colourful else obj.category, None)
            continue
        other = objects[twins[0]]
        if len(twins) == 1 and other.colour != obj.colour:
            phrases[index] = (f"{obj.colour} {obj.category}", "colour")
        elif len(twins) == 1 and max(obj.area, other.area) > 1.6 * min(obj.area, other.area):
            word = "big" if obj.area > other.area else "small"
            phrases[index] = (f"{word} {obj.category}", "size")
        elif len(twins) == 1 and (words := _position_words(objects, index, twins[0])):
            phrases[index] = (f"{obj.category} {words[0]}", "position")
        # Otherwise the target cannot be named unambiguously: it stays a distractor.
    return phrases


def _composition_ok(split: str, categories: list[str]) -> bool:
    """Placement can drop objects; an unseen scene must keep a target and a Seen distractor."""
    if not categories:
        return False
    if split != "unseen":
        return True
    unseen = sum(name in UNSEEN_CATEGORIES for name in categories)
    return 0 < unseen < len(categories)


def generate_scene(
    seed: int,
    split: str,
    index: int,
    size: int = IMAGE_SIZE,
    version: str | None = None,
    unfamiliar: float = 0.0,
) -> Scene:
    """Render scene `index` of the (seed, split) stream; same arguments → identical arrays.

    `version` picks the generator ("1.1.0" = benchmark v1, "2.0.0" = maskgrasp.data.scene_v2);
    None means GENERATOR_VERSION. `unfamiliar`: v2's training-only unfamiliar objects
    (maskgrasp.data.unfamiliar).
    """
    if generator_version(version) == GENERATOR_V2:
        from maskgrasp.data.scene_v2 import generate_scene_v2  # it builds on this module

        return generate_scene_v2(seed, split, index, size, unfamiliar)
    if unfamiliar:
        raise ValueError("unfamiliar objects need generator v2 (data.generator)")
    rng = np.random.default_rng([seed, SPLIT_CODES[split], index])
    for _ in range(10):
        names = _choose_categories(rng, split)
        placed, layers, id_map, part_map = _place_objects(rng, names, size)
        if _composition_ok(split, [p.model.category for p in placed]):
            break
    table_name, table = background(rng, size)
    object_tones = [_instance_colours(rng, p.model.category) for p in placed]
    image = composite_objects(rng, table, layers, [tones for _, tones in object_tones], id_map)

    objects = [
        scene_object(candidate, layer, slot + 1, object_tones[slot][0], id_map, part_map)
        for slot, (candidate, layer) in enumerate(zip(placed, layers, strict=True))
    ]

    targets = [
        i for i, obj in enumerate(objects)
        if len(obj.grasps) and (split != "unseen" or obj.category in UNSEEN_CATEGORIES)
    ]  # fmt: skip
    prompts: list[Prompt] = []
    for index_in_scene, (phrase, reason) in sorted(_target_phrases(rng, objects, targets).items()):
        obj = objects[index_in_scene]
        parts = sorted(obj.part_grasps)
        part = str(rng.choice(parts)) if parts and rng.random() < PART_PROMPT_PROBABILITY else None
        text = (
            prompt_text.part_prompt(rng, phrase, part)
            if part
            else prompt_text.object_prompt(rng, phrase)
        )
        prompts.append(Prompt(text, obj.category, index_in_scene, part, reason))
    prompts += _absent_prompts(rng, split, objects, len(prompts))
    caption = prompt_text.caption(rng, [(o.colour, o.category) for o in objects], table_name)
    sid = scene_id(seed, split, index, GENERATOR_V1)
    return Scene(sid, image, objects, prompts, caption, table_name)


def _absent_prompts(
    rng: np.random.Generator, split: str, objects: list[SceneObject], present_count: int
) -> list[Prompt]:
    """About ABSENT_FRACTION of all prompts name a category that is not on the table."""
    expected = present_count * ABSENT_FRACTION / (1 - ABSENT_FRACTION) if present_count else 0.5
    count = int(expected) + int(rng.random() < expected - int(expected))
    in_scene = {obj.category for obj in objects}
    # A Seen-split scene (training, Seen test) never names an Unseen category, not even as an
    # absent target: otherwise the presence head learns "Unseen name = absent" from training.
    pool = {"seen": SEEN_CATEGORIES, "unseen": UNSEEN_CATEGORIES}.get(split, tuple(BY_NAME))
    candidates = [name for name in pool if name not in in_scene]
    look_alikes = [
        name for obj in objects for name in BY_NAME[obj.category].look_alikes
        if name in candidates
    ]  # fmt: skip
    chosen: list[str] = []
    for _ in range(count):
        options = look_alikes if look_alikes and rng.random() < 0.5 else candidates
        options = [name for name in options if name not in chosen]
        if not options:
            break
        chosen.append(str(rng.choice(options)))
    return [Prompt(prompt_text.object_prompt(rng, name), name, None) for name in chosen]


if __name__ == "__main__":
    output = sys.argv[1] if len(sys.argv) > 1 else "scene.png"
    demo = generate_scene(0, "seen", 0)
    cv2.imwrite(output, cv2.cvtColor(demo.image, cv2.COLOR_RGB2BGR))
    print(demo.scene_id, demo.caption)
    for demo_prompt in demo.prompts:
        print(" ", demo_prompt)
