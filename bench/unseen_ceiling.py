"""How often an Unseen prompt can name its object without knowing what the Unseen name looks like.

A reader that knows every Seen category on sight and reads colour, size and position perfectly,
but has never seen an Unseen name next to a picture, can still rule out every Seen object (an
Unseen prompt's target is always Unseen) and, by the prompt's attribute, the objects that do not
fit it. Among the Unseen objects left it can only guess. Its chance of picking the target object,
averaged over present prompts, bounds what grounding by elimination gives; anything above it
must come from what the text encoder knows of the Unseen names themselves (MiniLM placing
"ladle" near "spoon"), which is also what pulls a model toward the Seen look-alike.

The attributes follow the generator's phrasing (maskgrasp.data.scene._target_phrases): a colour
word picks the objects of that colour; a size or position word tells the target from its twins
(objects of its category) and nothing more. Object colours come from the scene captions.

    python -m bench.unseen_ceiling --data data/bench_v1/test/unseen [--json results/x.json]
"""

from __future__ import annotations

import argparse
import json
import re
from collections import defaultdict
from pathlib import Path

from maskgrasp.data.categories import COLOURS
from maskgrasp.data.layout import SampleRecord, index_folder, read_scene_description

SIZE_AND_POSITION_WORDS = frozenset(
    {"big", "small", "left", "right", "top", "bottom", "leftmost", "rightmost"}
)


def object_colours(caption: str, names: list[str]) -> list[str | None]:
    """Each object's colour word, read in order from a caption "... a red mug, a blue cup ..."."""
    colours: list[str | None] = []
    position = 0
    for name in names:
        match = re.compile(rf"\b(\w+) {re.escape(name)}\b").search(caption, position)
        if match is None:
            colours.append(None)
            continue
        colours.append(match.group(1) if match.group(1) in COLOURS else None)
        position = match.end()
    return colours


def prompt_colour(prompt: str, category: str) -> str | None:
    """The colour word the prompt uses, not counting the category's own name ("orange")."""
    words = re.findall(r"[a-z]+", prompt.lower())
    for colour in COLOURS:
        uses = words.count(colour) - (colour in category.split())
        if uses > 0:
            return colour
    return None


def elimination_chance(
    sample: SampleRecord, names: list[str], colours: list[str | None], seen: set[str]
) -> float:
    """Chance that a Seen-knowing, attribute-reading guesser picks the target of `sample`."""
    assert sample.object_index is not None, "present prompts only"
    target = sample.object_index
    candidates = [i for i, name in enumerate(names) if name not in seen or i == target]
    colour = prompt_colour(sample.prompt, sample.category)
    if colour is not None:
        candidates = [i for i in candidates if colours[i] == colour or i == target]
    elif SIZE_AND_POSITION_WORDS & set(re.findall(r"[a-z]+", sample.prompt.lower())):
        candidates = [i for i in candidates if names[i] != names[target] or i == target]
    return 1.0 / len(candidates)


def clue(sample: SampleRecord, names: list[str], colours: list[str | None], seen: set[str]) -> str:
    """What names the target when its name is of no help: "colour", "elimination" or "guess"."""
    if elimination_chance(sample, names, colours, seen) < 1.0:
        return "guess"
    return "colour" if prompt_colour(sample.prompt, sample.category) else "elimination"


def folder_colours(folder: Path, scenes: list[str]) -> dict[str, list[str | None]]:
    """Every scene's object colours, from its caption."""
    return {
        scene: object_colours(
            *read_scene_description(folder / "scene_description" / f"{scene}.pkl")
        )
        for scene in scenes
    }


def unseen_ceiling(folder: Path) -> dict[str, float]:
    """Mean elimination chance over the folder's present prompts, overall and per prompt kind."""
    index = index_folder(folder)
    if index.benchmark is None:
        raise SystemExit(f"{folder}: no benchmark.json, so the Seen categories are unknown")
    seen = set(index.benchmark["seen_categories"])
    colours = folder_colours(folder, index.scenes)
    by_kind: dict[str, list[float]] = defaultdict(list)
    for sample in index.samples:
        if sample.present:
            chance = elimination_chance(
                sample, index.object_names[sample.scene], colours[sample.scene], seen
            )
            by_kind[sample.kind].append(chance)
            by_kind["all"].append(chance)
    if not by_kind:
        raise SystemExit(f"{folder}: no present prompts")
    report = {f"ceiling ({kind})": sum(v) / len(v) for kind, v in by_kind.items()}
    report["present prompts"] = float(len(by_kind["all"]))
    report["resolved outright"] = sum(c == 1.0 for c in by_kind["all"]) / len(by_kind["all"])
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=Path("data/bench_v1/test/unseen"))
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    report = unseen_ceiling(args.data)
    for key, value in report.items():
        print(f"{key}: {value:.0f}" if key == "present prompts" else f"{key}: {value:.3f}")
    if args.json:
        args.json.write_text(json.dumps({"data": str(args.data), **report}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
