"""The real-frame check: real photos, boxes around named objects, prompts for absent objects.

Each photo's file bytes go through the service's inference path (bench.served: decode →
preprocess → model → postprocess). For a prompt naming an object in the photo, pointing is
right when the top-1 grasp's centre lies inside that object's box (the top-1 with the presence
gate left open); presence is right when the model says found for a present object and not
found for an absent one, at the shipped threshold. "Served right" = found and pointing right:
what a robot asking the service would get.

    python -m bench.realframes --model models/default [--frames data_real/frames.json] \
        [--votes K] [--json results/realframes.json] [--markdown docs/results.md]

The frames file (format 1, see data_real/README.md) lists per photo: `image` (a path relative
to the file), `present`: [{"prompt", "box": [x0, y0, x1, y1]}] in the photo's pixels as
displayed, and `absent`: [prompt, ...]. A team adds its own frames with a file of the same
format and `--frames`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bench.results_sections import write_section
from bench.served import ServedModel
from maskgrasp import imageio
from maskgrasp.metrics import bootstrap_interval

DEFAULT_FRAMES = Path(__file__).resolve().parents[1] / "data_real" / "frames.json"
FRAMES_FORMAT = 1


class FramesError(ValueError):
    """The frames file is malformed or names a photo that is not there."""


@dataclass(frozen=True)
class LabelledPrompt:
    image: str
    prompt: str
    box: tuple[float, float, float, float] | None  # None: the object is absent


@dataclass
class PromptOutcome:
    image: str
    prompt: str
    present: bool
    found: bool
    presence: float
    top1_centre: list[float] | None
    pointing: bool | None  # None for absent prompts
    box_share: float | None  # box area / photo area: the pointing rate of a random centre

    @property
    def presence_right(self) -> bool:
        return self.found == self.present


def _box(value: Any, where: str) -> tuple[float, float, float, float]:
    if not isinstance(value, list) or len(value) != 4:
        raise FramesError(f"{where}: box must be [x0, y0, x1, y1], got {value!r}")
    x0, y0, x1, y1 = (float(number) for number in value)
    if not (x0 < x1 and y0 < y1):
        raise FramesError(f"{where}: box {value} needs x0 < x1 and y0 < y1")
    return x0, y0, x1, y1


def read_frames(path: Path) -> dict[Path, list[LabelledPrompt]]:
    """{photo path: its labelled prompts}, checked; raises FramesError."""
    try:
        spec = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise FramesError(f"{path}: {error}") from error
    if spec.get("format") != FRAMES_FORMAT:
        raise FramesError(f"{path}: format must be {FRAMES_FORMAT}, got {spec.get('format')!r}")
    frames: dict[Path, list[LabelledPrompt]] = {}
    for number, frame in enumerate(spec.get("frames", [])):
        image = path.parent / str(frame.get("image", ""))
        where = f"{path} frame {number} ({frame.get('image')})"
        if not image.is_file():
            raise FramesError(f"{where}: no such photo {image}")
        labelled = [
            LabelledPrompt(frame["image"], str(entry["prompt"]), _box(entry.get("box"), where))
            for entry in frame.get("present", [])
        ]
        labelled += [LabelledPrompt(frame["image"], str(p), None) for p in frame.get("absent", [])]
        if not labelled:
            raise FramesError(f"{where}: no present or absent prompts")
        frames[image] = labelled
    if not frames:
        raise FramesError(f"{path}: no frames")
    return frames


def inside(centre: tuple[float, float], box: tuple[float, float, float, float]) -> bool:
    x, y = centre
    x0, y0, x1, y1 = box
    return x0 <= x <= x1 and y0 <= y <= y1


def box_share(box: tuple[float, float, float, float], width: int, height: int) -> float:
    """The share of a width × height photo that `box` covers (clipped to the photo)."""
    x0, y0, x1, y1 = max(box[0], 0.0), max(box[1], 0.0), min(box[2], width), min(box[3], height)
    return max(0.0, x1 - x0) * max(0.0, y1 - y0) / (width * height)


def measure(
    served: ServedModel, frames: dict[Path, list[LabelledPrompt]], votes: int = 1
) -> list[PromptOutcome]:
    outcomes = []
    for image, labelled in frames.items():
        data = image.read_bytes()
        header = imageio.inspect(data)
        answers = served.answer(data, [entry.prompt for entry in labelled], votes)
        for entry, answer in zip(labelled, answers, strict=True):
            centre = None if answer.top1 is None else (float(answer.top1[0]), float(answer.top1[1]))
            pointing, share = None, None
            if entry.box is not None:
                pointing = centre is not None and inside(centre, entry.box)
                share = round(box_share(entry.box, header.width, header.height), 4)
            outcomes.append(
                PromptOutcome(
                    image=entry.image,
                    prompt=entry.prompt,
                    present=entry.box is not None,
                    found=answer.found,
                    presence=answer.presence,
                    top1_centre=None if centre is None else [round(v, 1) for v in centre],
                    pointing=pointing,
                    box_share=share,
                )
            )
    return outcomes


def _rate(values: list[bool]) -> dict[str, Any]:
    if not values:
        return {"rate": None, "ci95": None, "n": 0}
    return {
        "rate": float(np.mean(values)),
        "ci95": list(bootstrap_interval(values)),
        "n": len(values),
    }


def summarise(outcomes: list[PromptOutcome]) -> dict[str, Any]:
    present = [o for o in outcomes if o.present]
    absent = [o for o in outcomes if not o.present]
    return {
        "frames": len({o.image for o in outcomes}),
        "pointing": _rate([bool(o.pointing) for o in present]),
        "pointing_by_chance": (
            float(np.mean(np.asarray([o.box_share for o in present], np.float64)))
            if present
            else None
        ),
        "found_when_present": _rate([o.found for o in present]),
        "not_found_when_absent": _rate([not o.found for o in absent]),
        "presence_right": _rate([o.presence_right for o in outcomes]),
        "served_right": _rate([o.found and bool(o.pointing) for o in present]),
    }


def run(model: str | Path, frames_path: Path = DEFAULT_FRAMES, votes: int = 1) -> dict[str, Any]:
    served = ServedModel(model)
    outcomes = measure(served, read_frames(frames_path), votes)
    return {
        "model": str(model),
        "votes": votes,
        "model_card": served.describe(),
        "frames_file": str(frames_path),
        "presence_threshold": served.presence_threshold,
        "summary": summarise(outcomes),
        "prompts": [asdict(outcome) for outcome in outcomes],
    }


def _show(entry: dict[str, Any]) -> str:
    if entry["rate"] is None:
        return "-"
    low, high = entry["ci95"]
    return f"{entry['rate']:.2f} [{low:.2f}, {high:.2f}] (n={entry['n']})"


def render_section(report: dict[str, Any]) -> str:
    """docs/results.md's real-frame section from a report."""
    summary = report["summary"]
    votes = int(report.get("votes", 1))
    lines = [
        "## Real frames (pointing and presence)"
        if votes == 1
        else f"### Real frames with the shift vote (`votes = {votes}`)",
        "",
        f"Generated by `{report['generated_by']}` on {report['date']}: "
        f"{report['model_card']}, presence threshold {report['presence_threshold']}. The "
        "photos, their sources and licences and how to add frames: data_real/README.md.",
        "",
        "Each photo's bytes go through the service's pipeline (bench/served.py). Pointing: the "
        "top-1 grasp's centre lies inside the named object's box (presence gate open); "
        "served right: found at the threshold and pointing right; chance: the share of the "
        "photo a box covers, averaged over present prompts. Brackets: 95% bootstrap intervals.",
        "",
        "| figure | rate |",
        "|---|---|",
        f"| pointing (present prompts) | {_show(summary['pointing'])} |",
        f"| pointing of a random centre (chance) | {summary['pointing_by_chance']:.2f} |",
        f"| found when present | {_show(summary['found_when_present'])} |",
        f"| not found when absent | {_show(summary['not_found_when_absent'])} |",
        f"| served right (found and pointing right) | {_show(summary['served_right'])} |",
        "",
        "| photo | pointing right | found when present | not found when absent |",
        "|---|---|---|---|",
    ]
    for image in dict.fromkeys(prompt["image"] for prompt in report["prompts"]):
        rows = [prompt for prompt in report["prompts"] if prompt["image"] == image]
        present = [row for row in rows if row["present"]]
        absent = [row for row in rows if not row["present"]]

        def count(values: list[bool]) -> str:
            return f"{sum(values)} / {len(values)}" if values else "–"

        lines.append(
            f"| {image} | {count([bool(row['pointing']) for row in present])} "
            f"| {count([row['found'] for row in present])} "
            f"| {count([not row['found'] for row in absent])} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.realframes", description=__doc__)
    parser.add_argument("--model", required=True, help="exported folder (models/NAME)")
    parser.add_argument("--frames", type=Path, default=DEFAULT_FRAMES, help="frames JSON file")
    parser.add_argument("--votes", type=int, default=1, help="the request option `votes`")
    parser.add_argument("--json", type=Path, help="write the report here")
    parser.add_argument("--markdown", type=Path, help="write the section into this file")
    parser.add_argument("--section", default="realframes", help="its name there")
    args = parser.parse_args(argv)
    try:
        report = run(args.model, args.frames, args.votes)
    except FramesError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    report["generated_by"] = f"python -m bench.realframes --model {args.model}"
    if args.frames != DEFAULT_FRAMES:
        report["generated_by"] += f" --frames {args.frames}"
    if args.votes > 1:
        report["generated_by"] += f" --votes {args.votes}"
    report["date"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    for outcome in report["prompts"]:
        verdict = "absent" if not outcome["present"] else ("on" if outcome["pointing"] else "off")
        found = "found" if outcome["found"] else "not found"
        print(
            f"{outcome['image']:18} {outcome['prompt']:34} {verdict:6} {found:9} "
            f"presence {outcome['presence']:.3f} centre {outcome['top1_centre']}"
        )
    summary = report["summary"]
    print(f"threshold {report['presence_threshold']}, {summary['frames']} frames")
    print(f"pointing by chance     {summary['pointing_by_chance']:.2f} (mean box share)")
    for name in ("pointing", "found_when_present", "not_found_when_absent", "served_right"):
        print(f"{name:22} {_show(summary[name])}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    if args.markdown:
        write_section(args.markdown, args.section, render_section(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
