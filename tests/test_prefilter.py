"""The anti-aliasing prefilter: one rule (maskgrasp.preprocess.prefilter) for training views,
checkpoint evaluation, the exported card and the served pipeline.

On real parts: generated scenes, OpenCV resampling, a real export of a tiny model, the real
pipeline of an exported folder.

    python -m pytest -q tests/test_prefilter.py
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from maskgrasp.card import ModelCard, ModelFolderError
from maskgrasp.data import IMAGENET_MEAN, IMAGENET_STD
from maskgrasp.data.items import RawSample, make_item
from maskgrasp.data.scene import generate_scene
from maskgrasp.data.views import ViewRecipe, render_views
from maskgrasp.geometry import FRAME, SQUARE, Letterbox
from maskgrasp.model.registry import input_antialias
from maskgrasp.pipeline import GraspPipeline
from maskgrasp.preprocess import (
    REDUCE_FROM,
    fitted_input,
    fitted_inputs,
    model_input,
    prefilter,
)
from maskgrasp.recipe import load_recipe

MEAN, STD = np.array(IMAGENET_MEAN), np.array(IMAGENET_STD)


def scene_picture(index: int = 0) -> np.ndarray:
    return generate_scene(0, "seen", index).image


def raw_of(image: np.ndarray) -> RawSample:
    return RawSample(
        image=image,
        prompt="the cup",
        present=True,
        target_grasps=np.zeros((0, 5)),
        all_grasps=np.zeros((0, 5)),
        instance_masks=[],
        target_mask=np.zeros(image.shape[:2], bool),
        sample_id="s",
        category="cup",
    )


def test_prefilter_blurs_by_the_downscale_and_only_then() -> None:
    impulse = np.zeros((101, 101, 3), np.float32)  # float: uint8 would round the tails away
    impulse[50, 50] = 1.0
    unchanged, reduction = prefilter(impulse, 0.5, 0.0)
    assert unchanged is impulse and reduction == 1
    assert prefilter(impulse, 1.0, 0.5)[0] is impulse  # no downscale: nothing to alias
    assert prefilter(impulse, 2.0, 0.5)[0] is impulse
    blurred, reduction = prefilter(impulse, 0.3, 0.5)
    assert reduction == 1 and blurred.shape == impulse.shape
    # sigma = 0.5 / 0.3 source pixels: the impulse's spread along a row.
    row = blurred.astype(np.float64)[50, :, 0] / blurred[50, :, 0].sum()
    positions = np.arange(101) - 50
    assert np.sqrt((row * positions**2).sum()) == pytest.approx(0.5 / 0.3, abs=0.1)
    with pytest.raises(ValueError):
        prefilter(impulse, 0.5, -0.1)


def test_a_large_frame_is_reduced_first_to_nearly_the_same_input() -> None:
    """From sigma ≥ REDUCE_FROM the prefilter averages whole blocks before a smaller blur: the
    model input of a 3840×2160 frame is that of the full-size blur to a fraction of a grey level,
    while a 640×480 frame's (sigma 1.07) is untouched by it."""
    rng = np.random.default_rng(0)
    picture = cv2.resize(scene_picture(), (3840, 2160), interpolation=cv2.INTER_CUBIC)
    noise = rng.integers(-20, 21, picture.shape)
    frame = np.clip(picture.astype(np.int16) + noise, 0, 255).astype(np.uint8)
    box = Letterbox.fit(3840, 2159, 224, FRAME)  # an odd height: the last row is replicated
    frame = frame[:2159]
    source, reduction = prefilter(frame, box.scale, 0.5)
    assert 0.5 / box.scale >= REDUCE_FROM and reduction == 4
    assert source.shape == (540, 960, 3) and source.dtype == np.uint8
    fast = fitted_input(source, box, MEAN, STD, reduction)
    sigma = 0.5 / box.scale
    full_size = fitted_input(cv2.GaussianBlur(frame, (0, 0), sigma), box, MEAN, STD)
    grey_level = 1 / 255 / max(STD)
    assert np.abs(fast - full_size).mean() < 0.5 * grey_level
    assert (
        np.abs(fast - full_size).mean()
        < 0.1 * np.abs(full_size - fitted_input(frame, box, MEAN, STD)).mean()
    )
    with pytest.raises(ValueError, match="reduced by 4"):
        fitted_input(frame, box, MEAN, STD, reduction)
    small = Letterbox.fit(640, 480, 224, FRAME)
    assert prefilter(frame[:480, :640], small.scale, 0.5)[1] == 1


def test_a_frame_and_its_picture_alias_alike_with_the_prefilter() -> None:
    """What it is for: a 416² scene and the same scene resized to 480² (as a camera would take
    it) give closer model inputs when both are prefiltered for their own downscale."""
    differences = {}
    for antialias in (0.0, 0.5):
        gaps = []
        for index in range(3):
            picture = scene_picture(index)
            larger = cv2.resize(picture, (480, 480), interpolation=cv2.INTER_AREA)
            small, _ = model_input(picture, 224, MEAN, STD, SQUARE, antialias)
            large, _ = model_input(larger, 224, MEAN, STD, SQUARE, antialias)
            gaps.append(float(np.abs(small - large).mean()))
        differences[antialias] = np.mean(gaps)
    assert differences[0.5] < 0.8 * differences[0.0], differences


def test_training_items_and_served_inputs_share_the_prefilter() -> None:
    """make_item (training views, checkpoint evaluation) and model_input (the pipeline) give
    the same input bit for bit for a 640×480 frame with the prefilter, and not the plain one."""
    frame = np.empty((480, 640, 3), np.uint8)
    frame[:] = scene_picture()[0, 0]
    frame[:416, :416] = scene_picture()
    trained = make_item(raw_of(frame), 224, resize=FRAME, antialias=0.5)["image"].numpy()
    served, box = model_input(frame, 224, MEAN, STD, FRAME, 0.5)
    assert served.shape == (1, 3, 224, 320)
    np.testing.assert_array_equal(served[0], trained)
    plain, _ = model_input(frame, 224, MEAN, STD, FRAME)
    assert np.abs(plain - served).mean() > 0.01
    large = cv2.resize(frame, (1282, 962), interpolation=cv2.INTER_CUBIC)  # reduced by 2
    trained = make_item(raw_of(large), 224, resize=FRAME, antialias=0.5)["image"].numpy()
    served, box = model_input(large, 224, MEAN, STD, FRAME, 0.5)
    assert prefilter(large, box.scale, 0.5)[1] == 2
    np.testing.assert_array_equal(served[0], trained)


def test_views_carry_the_prefilter_and_old_pools_keep_their_keys() -> None:
    plain = ViewRecipe(num_scenes=2)
    filtered = ViewRecipe(num_scenes=2, antialias=0.5)
    values = plain.to_dict()
    del values["antialias"]
    assert ViewRecipe.from_dict(values) == plain and ViewRecipe.from_dict(values).key() == (
        plain.key()
    )
    assert filtered.key() != plain.key()
    assert ViewRecipe.from_dict(filtered.to_dict()) == filtered
    (plain_view, *_), _ = render_views(plain, 1)
    (filtered_view, *_), _ = render_views(filtered, 1)
    np.testing.assert_array_equal(plain_view.instance_ids, filtered_view.instance_ids)
    np.testing.assert_array_equal(plain_view.grasps, filtered_view.grasps)
    assert np.abs(plain_view.image - filtered_view.image).mean() > 0.005


def test_a_checkpoint_is_fed_as_it_trained_unless_told() -> None:
    assert input_antialias(None) == 0.0
    assert input_antialias({"data": {"seed": 0}}) == 0.0  # recipes from before the prefilter
    assert input_antialias({"data": {"antialias": 0.5}}) == 0.5


def test_export_writes_the_prefilter_and_the_pipeline_serves_it(
    tiny_model_dir: Path, tiny_text_encoder_dir: Path, tmp_path: Path
) -> None:
    """The card says the prefilter the export was given (default: the training recipe's); the
    pipeline feeds every vote copy through it; a card without it is read as none; a bad value
    is refused."""
    from conftest import build_tiny_grasp_model

    from export.pipeline import ExportOptions, export_model_folder

    text_dir = tiny_text_encoder_dir
    assert ModelCard.read(tiny_model_dir).antialias == 0.0
    recipe = load_recipe(None)
    recipe["data"]["antialias"] = 0.7
    trained = tmp_path / "trained"
    export_model_folder(
        build_tiny_grasp_model(),
        text_dir,
        trained,
        ExportOptions(name="t", provenance={"recipe": recipe}),
    )
    assert ModelCard.read(trained).antialias == 0.7
    served = tmp_path / "served"
    export_model_folder(
        build_tiny_grasp_model(),
        text_dir,
        served,
        ExportOptions(name="s", provenance={"recipe": recipe}, antialias=0.5),
    )
    card = ModelCard.read(served)
    assert card.antialias == 0.5
    pipeline = GraspPipeline(served)
    picture = cv2.resize(scene_picture(), (150, 150), interpolation=cv2.INTER_AREA)
    frame = pipeline.prepare(picture, votes=3)
    box = Letterbox.fit(150, 150, card.input_size, card.resize)
    expected, _ = model_input(picture, card.input_size, card.mean, card.std, card.resize, 0.5)
    np.testing.assert_array_equal(frame.model_input, expected[0])
    with pytest.raises(ValueError, match="one scale"):
        fitted_inputs(picture, [box, Letterbox.fit(300, 300, 224)], card.mean, card.std, 0.5)
    source, reduction = prefilter(picture, box.scale, 0.5)
    for tensor, copy in frame.shifted:
        expected_copy = fitted_input(source, copy, card.mean, card.std, reduction)
        np.testing.assert_array_equal(tensor, expected_copy[0])

    document = json.loads((served / "card.json").read_text())
    del document["preprocess"]["antialias"]
    assert ModelCard.from_dict(document).antialias == 0.0
    document["preprocess"]["antialias"] = -1
    with pytest.raises(ModelFolderError, match="antialias"):
        ModelCard.from_dict(document)
