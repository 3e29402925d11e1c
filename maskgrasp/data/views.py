"""Scene views: K augmented model inputs of one synthetic scene, the unit of the training pool.

A view is one draw of the whole augmentation chain (camera simulation, maskgrasp.data.augment,
then flip / rotation / zoom / colour jitter and the letterbox of maskgrasp.data.dataset) applied
to a rendered scene, with every label moved along: the normalised input [3,S,S], the instance id
map at input resolution (what the correspondence loss needs of the masks), every grasp tagged
with its object and part, and whether the view is mirrored (its prompts then swap left/right).
Views are deterministic in (ViewRecipe, scene index, view index), so the feature cache
(maskgrasp.data.pool) and models that cannot use it (the baselines) see the same data.

    python -m maskgrasp.data.views   # renders the views of one scene and prints their labels
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from maskgrasp.data.augment import CameraSimulation, simulate_camera
from maskgrasp.data.items import Augmentation, RawSample, jpeg_roundtrip, make_item
from maskgrasp.data.prompts import mirror_prompt
from maskgrasp.data.scene import GENERATOR_VERSION, Scene, generate_scene
from maskgrasp.preprocess import NO_ANTIALIAS, pixel_centre_warp

NO_PART = -1
BACKGROUND = 255  # id-map value of pixels on no object
KEY_NEUTRAL_DEFAULTS: dict[str, float] = {"antialias": NO_ANTIALIAS, "unfamiliar": 0.0}


@dataclass(frozen=True)
class ViewRecipe:
    """Everything that decides a view's pixels and labels (part of the pool's cache key)."""

    seed: int = 0
    split: str = "seen"
    num_scenes: int = 50_000
    views_per_scene: int = 2
    input_size: int = 224
    generator: str = GENERATOR_VERSION
    augmentation: Augmentation = field(default_factory=lambda: Augmentation(enabled=True))
    camera: CameraSimulation = field(default_factory=CameraSimulation)
    antialias: float = NO_ANTIALIAS  # maskgrasp.preprocess.prefilter before the letterbox warp
    unfamiliar: float = 0.0  # share of scenes with an unfamiliar object (maskgrasp.data.unfamiliar)

    @property
    def num_views(self) -> int:
        return self.num_scenes * self.views_per_scene

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def key(self) -> str:
        values = self.to_dict()
        # Fields added after pools were first rendered leave the key out at their default, so
        # those pools keep their keys (and features).
        for name, default in KEY_NEUTRAL_DEFAULTS.items():
            if values[name] == default:
                del values[name]
        return hashlib.sha256(json.dumps(values, sort_keys=True).encode()).hexdigest()[:16]

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> ViewRecipe:
        values = dict(values)
        augmentation = dict(values.pop("augmentation", {}))
        if "zoom" in augmentation:
            augmentation["zoom"] = tuple(augmentation["zoom"])
        camera: dict[str, Any] = {
            k: tuple(v) if isinstance(v, list) else v for k, v in values.pop("camera", {}).items()
        }
        return cls(
            **values, augmentation=Augmentation(**augmentation), camera=CameraSimulation(**camera)
        )


@dataclass
class ScenePrompt:
    text: str
    object_index: int | None  # None: the named object is absent
    group: int  # NO_PART for the whole object, else the index of its (object, part) grasps
    category: str
    # The target's colour when no other object in the scene has it (the colour alone names the
    # target; maskgrasp.data.novel_names.UnknownNouns), else None.
    unique_colour: str | None = None


@dataclass
class View:
    image: np.ndarray  # float32 [3,S,S], ImageNet-normalised
    instance_ids: np.ndarray  # uint8 [S,S], object index or BACKGROUND
    grasps: np.ndarray  # float32 [G,7]: x, y, w, h, angle, object index, part group or NO_PART
    flipped: bool


def part_groups(scene: Scene) -> list[tuple[int, str]]:
    """The scene's (object index, part name) pairs that carry grasps, in a fixed order."""
    return [(i, part) for i, obj in enumerate(scene.objects) for part in obj.part_grasps]


def tagged_grasps(scene: Scene) -> np.ndarray:
    """Every object grasp (group NO_PART) and every named part's grasps (its group): [G,7]."""
    groups = {pair: g for g, pair in enumerate(part_groups(scene))}
    rows = []
    for index, obj in enumerate(scene.objects):
        pairs = [(NO_PART, obj.grasps)]
        pairs += [(groups[(index, part)], grasps) for part, grasps in obj.part_grasps.items()]
        for group, grasps in pairs:
            if len(grasps) == 0:
                continue
            tags = np.tile([index, group], (len(grasps), 1))
            rows.append(np.concatenate([np.asarray(grasps, np.float64)[:, :5], tags], axis=1))
    return np.concatenate(rows) if rows else np.zeros((0, 7))


def unique_colour(scene: Scene, index: int | None) -> str | None:
    """Object `index`'s colour if no other object of the scene shares it."""
    if index is None:
        return None
    colour = scene.objects[index].colour
    return colour if [o.colour for o in scene.objects].count(colour) == 1 else None


def scene_prompts(scene: Scene) -> list[ScenePrompt]:
    groups = {pair: g for g, pair in enumerate(part_groups(scene))}
    return [
        ScenePrompt(
            p.text,
            p.object_index,
            NO_PART if p.part is None else groups[(p.object_index, p.part)],  # type: ignore[index]
            p.category,
            unique_colour(scene, p.object_index),
        )
        for p in scene.prompts
    ]


def source_id_map(scene: Scene) -> np.ndarray:
    """uint8 [H,W]: the object each pixel shows (visible masks are disjoint), or BACKGROUND."""
    ids = np.full(scene.image.shape[:2], BACKGROUND, np.uint8)
    for index, obj in enumerate(scene.objects):
        ids[obj.mask] = index
    return ids


def render_views(recipe: ViewRecipe, scene_index: int) -> tuple[list[View], list[ScenePrompt]]:
    """The recipe's K views of scene `scene_index` and the scene's prompts (unmirrored)."""
    scene = generate_scene(
        recipe.seed,
        recipe.split,
        scene_index,
        version=recipe.generator,
        unfamiliar=recipe.unfamiliar,
    )
    grasps = tagged_grasps(scene)
    views = []
    ids = source_id_map(scene)
    for view_index in range(recipe.views_per_scene):
        rng = np.random.default_rng([recipe.seed, scene_index, view_index, 13])
        if recipe.camera.enabled:
            image, moved_ids, moved = simulate_camera(
                scene.image, ids, grasps, rng, recipe.camera, BACKGROUND
            )
        else:  # as the on-the-fly path: the on-disk test sets' JPEG quality
            image, moved_ids, moved = jpeg_roundtrip(scene.image), ids, grasps
        raw = RawSample(
            image=image,
            prompt="",
            present=True,
            target_grasps=moved,
            all_grasps=np.zeros((0, 5)),
            instance_masks=[],  # the id map below moves with the same matrix, in one warp
            target_mask=np.zeros(image.shape[:2], bool),
            sample_id=scene.scene_id,
            category="",
        )
        item = make_item(
            raw, recipe.input_size, recipe.augmentation, rng, antialias=recipe.antialias
        )
        size = recipe.input_size
        warped_ids = cv2.warpAffine(
            moved_ids,
            pixel_centre_warp(item["input_matrix"]),
            (size, size),
            flags=cv2.INTER_NEAREST,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=BACKGROUND,
        )
        views.append(
            View(
                image=item["image"].numpy(),
                instance_ids=warped_ids,
                grasps=item["gt_grasps"].numpy().reshape(-1, 7),
                flipped=bool(item["flipped"]),
            )
        )
    return views, scene_prompts(scene)


def prompt_text(prompt: ScenePrompt, flipped: bool) -> str:
    return mirror_prompt(prompt.text) if flipped else prompt.text


def prompt_targets(grasps: np.ndarray, prompt: ScenePrompt) -> tuple[np.ndarray, np.ndarray]:
    """A view's tagged grasps [G,7] -> (the prompt's target grasps, every object grasp), [.,5]."""
    whole = grasps[:, 6] == NO_PART
    if prompt.object_index is None:
        target = np.zeros(len(grasps), bool)
    else:
        target = (grasps[:, 5] == prompt.object_index) & (grasps[:, 6] == prompt.group)
    return grasps[target, :5], grasps[whole, :5]


if __name__ == "__main__":
    rendered, prompts = render_views(ViewRecipe(num_scenes=1), 0)
    for view in rendered:
        print(
            view.image.shape,
            view.grasps.shape,
            "flipped",
            view.flipped,
            np.unique(view.instance_ids),
        )
    for p in prompts:
        print(p, "->", [len(t) for t in prompt_targets(rendered[0].grasps, p)])
