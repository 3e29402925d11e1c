"""bench.unseen_ceiling: the chance of naming an Unseen prompt's object by elimination and
attributes alone, on hand-built scenes and on a generated Unseen folder."""

from __future__ import annotations

import json
from pathlib import Path

from bench.unseen_ceiling import clue, elimination_chance, main, object_colours, unseen_ceiling
from maskgrasp.data.layout import SampleRecord, index_folder
from maskgrasp.data.synth import generate_folder

SEEN = {"spoon", "cup", "pen"}


def chance(prompt: str, names: list[str], colours: list[str | None], target: int = 0) -> float:
    sample = SampleRecord("s_0", "s", prompt, names[target], target, None, "object")
    return elimination_chance(sample, names, colours, SEEN)


def test_seen_objects_are_ruled_out_and_unseen_ones_are_guessed_among() -> None:
    assert chance("Grab the ladle.", ["ladle", "spoon", "cup"], ["red", "red", "blue"]) == 1.0
    assert chance("Grab the ladle.", ["ladle", "comb", "spoon"], ["red", "blue", "red"]) == 0.5
    assert chance("Grab the red ladle.", ["ladle", "comb"], ["red", "blue"]) == 1.0
    assert chance("Grab the red ladle.", ["ladle", "comb", "key"], ["red", "red", "blue"]) == 0.5


def test_size_and_position_words_tell_a_target_from_its_twins_only() -> None:
    names, colours = ["ladle", "ladle", "comb"], ["red", "red", "blue"]
    assert chance("Grab the ladle on the left.", names, colours) == 0.5
    assert chance("Grab the ladle.", names, colours) == 1 / 3
    assert chance("Grab the big ladle.", ["ladle", "ladle", "pen"], colours) == 1.0


def test_the_colour_of_an_orange_is_not_its_name() -> None:
    names, colours = ["orange", "key"], ["orange", "blue"]
    assert chance("Give me the orange.", names, colours) == 0.5
    assert chance("Give me the orange orange.", names, colours) == 1.0


def test_clue_says_what_names_the_target_without_its_name() -> None:
    def clue_of(prompt: str, names: list[str], colours: list[str | None]) -> str:
        sample = SampleRecord("s_0", "s", prompt, names[0], 0, None, "object")
        return clue(sample, names, colours, SEEN)

    assert clue_of("Grab the red ladle.", ["ladle", "comb"], ["red", "blue"]) == "colour"
    assert clue_of("Grab the ladle.", ["ladle", "spoon"], ["red", "blue"]) == "elimination"
    assert clue_of("Grab the ladle.", ["ladle", "comb"], ["red", "blue"]) == "guess"


def test_captions_give_each_object_its_own_colour_in_order() -> None:
    caption = "The table holds a red marker, a blue cup and a black marker on a plain table."
    assert object_colours(caption, ["marker", "cup", "marker"]) == ["red", "blue", "black"]


def test_generated_unseen_folder(tmp_path: Path) -> None:
    folder = tmp_path / "unseen"
    generate_folder(folder, scenes=12, seed=2001, split="unseen", workers=1)
    report = unseen_ceiling(folder)
    index = index_folder(folder)
    seen = set(index.benchmark["seen_categories"])  # type: ignore[index]
    present = [s for s in index.samples if s.present]
    alone = [s for s in present if sum(n not in seen for n in index.object_names[s.scene]) == 1]
    assert report["present prompts"] == len(present) > 0
    assert report["resolved outright"] >= len(alone) / len(present)
    assert 0.0 < report["ceiling (all)"] <= 1.0
    out = tmp_path / "ceiling.json"
    assert main(["--data", str(folder), "--json", str(out)]) == 0
    assert json.loads(out.read_text())["ceiling (all)"] == report["ceiling (all)"]
