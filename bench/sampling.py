"""Sampling robustness: does a test image sent as a camera frame get the same top-1 grasp?

Each benchmark test image (416², read from the test folder) is answered through the inference
path the service uses (image bytes → decode → preprocess → model → postprocess):

* the reference: its pixels sent as PNG;
* the camera frame: resized to 480 × 480 (OpenCV area resampling), centred in a 640 × 480 frame
  filled with its border colour (the median of its outermost pixel ring), sent as JPEG quality 85
  (OpenCV); the frame's top-1 grasp is mapped back to 416² pixels.

Agreement is the share of present prompts whose frame top-1 matches the reference top-1 by the
official criterion (maskgrasp.metrics.grasp_success: angle ≤ 30°, IoU > 0.25); the top-1 success
of both against the target's grasps is reported alongside, and so are the same frame sent as PNG
(which separates the JPEG from the resampling) and the share of all prompts, absent ones too,
whose found / not found at the shipped presence threshold is the same on both. The top-1 is the
first grasp the service returns (inside the image, after NMS) with the presence gate left open,
so a prompt the model calls absent still has an answer to compare.

    python -m bench.sampling --model models/default --data data/bench_v1/test \
        [--limit N] [--votes K] [--json results/sampling.json] [--markdown docs/results.md]

--limit takes the first N prompts of each split (present and absent); the folder holds seen/
and unseen/. --votes K sends every picture, the reference too, with the request option `votes`
(the shift vote, maskgrasp.vote). --resized, --frame-width, --frame-height and --jpeg-quality
(0: PNG) change the frame, to tell its causes apart; --markdown writes the "sampling" section of
docs/results.md (bench.results_sections), --from-json renders one from a written report without
running.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from bench.results_sections import write_section
from bench.served import ServedModel
from maskgrasp import geometry
from maskgrasp.metrics import bootstrap_interval, grasp_success, harmonic_mean

Grasps = NDArray[np.float64]


@dataclass(frozen=True)
class FrameSpec:
    """How a square test image becomes a camera frame (`resized`² centred in width × height)."""

    resized: int = 480
    width: int = 640
    height: int = 480
    jpeg_quality: int | None = 85  # None: PNG

    @property
    def offset(self) -> tuple[int, int]:
        return (self.width - self.resized) // 2, (self.height - self.resized) // 2


CAMERA_FRAME = FrameSpec()
IDENTITY = FrameSpec(resized=416, width=416, height=416, jpeg_quality=None)


def encode(image: NDArray[np.uint8], jpeg_quality: int | None) -> bytes:
    """RGB uint8 [H,W,3] → PNG bytes, or JPEG bytes at `jpeg_quality`."""
    bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    if jpeg_quality is None:
        ok, data = cv2.imencode(".png", bgr)
    else:
        ok, data = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    if not ok:
        raise RuntimeError("OpenCV could not encode the image")
    return data.tobytes()


def border_colour(image: NDArray[np.uint8]) -> tuple[int, int, int]:
    """The median colour of the outermost pixel ring: what a camera sees around the scene."""
    ring = np.concatenate([image[0], image[-1], image[1:-1, 0], image[1:-1, -1]])  # [R,3]
    red, green, blue = np.median(ring, axis=0).round().astype(int).tolist()
    return red, green, blue


def camera_frame(image: NDArray[np.uint8], spec: FrameSpec) -> NDArray[np.uint8]:
    """A square RGB image resized to `spec.resized`² (area) and padded with its border colour."""
    height, width = image.shape[:2]
    if height != width:
        raise ValueError(f"the sampling benchmark takes square test images, got {width}x{height}")
    resized = cv2.resize(image, (spec.resized, spec.resized), interpolation=cv2.INTER_AREA)
    left, top = spec.offset
    right, bottom = spec.width - spec.resized - left, spec.height - spec.resized - top
    framed = cv2.copyMakeBorder(
        resized, top, bottom, left, right, cv2.BORDER_CONSTANT, value=border_colour(image)
    )
    return np.asarray(framed, dtype=np.uint8)


def frame_to_source(grasps: Grasps, spec: FrameSpec, source_size: int) -> Grasps:
    """Grasps in frame pixels → pixels of the `source_size`² image (uniform scale: angles kept)."""
    scale = spec.resized / source_size
    left, top = spec.offset
    mapped = geometry.as_grasps(grasps).copy() if np.size(grasps) else np.zeros((0, 5))
    mapped[:, 0] = (mapped[:, 0] - left) / scale
    mapped[:, 1] = (mapped[:, 1] - top) / scale
    mapped[:, 2:4] /= scale
    return mapped


def same_grasp(first: Grasps | None, second: Grasps | None) -> bool:
    """The official criterion between two rectangles (ours (5,)); no grasp matches nothing."""
    if first is None or second is None:
        return False
    return grasp_success(geometry.to_grasp_anything(first)[0], geometry.to_grasp_anything(second))


def succeeds(top1: Grasps | None, target_grasps: Grasps) -> bool:
    if top1 is None or len(target_grasps) == 0:
        return False
    return same_grasp(top1, target_grasps)


@dataclass
class PromptOutcome:
    split: str
    sample_id: str
    prompt: str
    present: bool
    agree: bool  # frame (JPEG) top-1 matches the reference top-1
    agree_png_frame: bool  # the same frame sent as PNG
    agree_jpeg_png: bool  # the frame as JPEG against the frame as PNG (same pixels before JPEG)
    success_reference: bool
    success_frame: bool
    success_png_frame: bool
    found_reference: bool
    found_frame: bool
    found_png_frame: bool


def measure_scene(
    served: ServedModel,
    image: NDArray[np.uint8],
    prompts: list[tuple[str, str, bool, Grasps]],
    split: str,
    spec: FrameSpec = CAMERA_FRAME,
    votes: int = 1,
) -> list[PromptOutcome]:
    """One test image and its prompts ((sample_id, prompt, present, target grasps)), 3 ways."""
    texts = [prompt for _, prompt, _, _ in prompts]
    reference = served.answer(encode(image, None), texts, votes)
    frame = camera_frame(image, spec)
    frame_answers = served.answer(encode(frame, spec.jpeg_quality), texts, votes)
    png_frame_answers = served.answer(encode(frame, None), texts, votes)
    size = image.shape[0]

    def back(top1: Grasps | None) -> Grasps | None:
        return None if top1 is None else frame_to_source(top1, spec, size)[0]

    outcomes = []
    for (sample_id, prompt, present, targets), ref, jpg, png in zip(
        prompts, reference, frame_answers, png_frame_answers, strict=True
    ):
        jpg_top1, png_top1 = back(jpg.top1), back(png.top1)
        outcomes.append(
            PromptOutcome(
                split=split,
                sample_id=sample_id,
                prompt=prompt,
                present=present,
                agree=same_grasp(jpg_top1, ref.top1),
                agree_png_frame=same_grasp(png_top1, ref.top1),
                agree_jpeg_png=same_grasp(jpg_top1, png_top1),
                success_reference=succeeds(ref.top1, targets),
                success_frame=succeeds(jpg_top1, targets),
                success_png_frame=succeeds(png_top1, targets),
                found_reference=ref.found,
                found_frame=jpg.found,
                found_png_frame=png.found,
            )
        )
    return outcomes


def _rate(values: list[bool]) -> dict[str, Any]:
    if not values:
        return {"rate": None, "ci95": None}
    return {"rate": float(np.mean(values)), "ci95": list(bootstrap_interval(values))}


def summarise(outcomes: list[PromptOutcome]) -> dict[str, Any]:
    """Agreement, success both ways and presence agreement, with 95% bootstrap intervals."""
    present = [o for o in outcomes if o.present]
    summary: dict[str, Any] = {"n_present": len(present), "n_prompts": len(outcomes)}
    for field in (
        "agree",
        "agree_png_frame",
        "agree_jpeg_png",
        "success_reference",
        "success_frame",
        "success_png_frame",
    ):
        summary[field] = _rate([getattr(o, field) for o in present])
    summary["presence_agree"] = _rate([o.found_reference == o.found_frame for o in outcomes])
    summary["presence_agree_png_frame"] = _rate(
        [o.found_reference == o.found_png_frame for o in outcomes]
    )
    return summary


def prompts_by_scene(dataset: Any, limit: int | None) -> dict[str, list[int]]:
    """Dataset positions of the first `limit` prompts, grouped by their scene."""
    count = len(dataset) if limit is None else min(limit, len(dataset))
    scenes: dict[str, list[int]] = defaultdict(list)
    for position in range(count):
        scenes[dataset.samples[position].scene].append(position)
    return scenes


def run(
    model: str | Path,
    data: Path,
    limit: int | None = None,
    spec: FrameSpec = CAMERA_FRAME,
    progress: bool = False,
    votes: int = 1,
) -> dict[str, Any]:
    from maskgrasp.evaluate import split_datasets

    served = ServedModel(model)
    report: dict[str, Any] = {
        "model": str(model),
        "model_card": served.describe(),
        "data": str(data),
        "limit_per_split": limit,
        "frame": asdict(spec),
        "votes": votes,
        "presence_threshold": served.presence_threshold,
        "splits": {},
    }
    started = time.perf_counter()
    everything: list[PromptOutcome] = []
    for split, dataset in split_datasets(data, "all").items():
        outcomes: list[PromptOutcome] = []
        for number, positions in enumerate(prompts_by_scene(dataset, limit).values()):
            raws = [dataset.raw(position) for position in positions]
            prompts = [(r.sample_id, r.prompt, bool(r.present), r.target_grasps) for r in raws]
            outcomes += measure_scene(served, raws[0].image, prompts, split, spec, votes)
            if progress and number % 50 == 0:
                print(f"{split}: {number} scenes, {len(outcomes)} prompts", file=sys.stderr)
        report["splits"][split] = summarise(outcomes)
        everything += outcomes
    report["splits"]["all"] = summarise(everything)
    splits = report["splits"]
    if "seen" in splits and "unseen" in splits:
        report["H_reference"] = harmonic_mean(
            splits["seen"]["success_reference"]["rate"] or 0.0,
            splits["unseen"]["success_reference"]["rate"] or 0.0,
        )
        report["H_frame"] = harmonic_mean(
            splits["seen"]["success_frame"]["rate"] or 0.0,
            splits["unseen"]["success_frame"]["rate"] or 0.0,
        )
    report["seconds"] = round(time.perf_counter() - started, 1)
    return report


def _show(entry: dict[str, Any]) -> str:
    if entry["rate"] is None:
        return "-"
    low, high = entry["ci95"]
    return f"{entry['rate']:.3f} [{low:.3f}, {high:.3f}]"


def table_lines(report: dict[str, Any]) -> list[str]:
    lines = [
        "| split | present prompts | agreement (frame as sent) | agreement (same frame as PNG) "
        "| frame as sent vs as PNG | top-1 success, 416² PNG | top-1 success, frame as sent "
        "| found / not found agreement |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for split, summary in report["splits"].items():
        lines.append(
            f"| {split} | {summary['n_present']} | {_show(summary['agree'])} "
            f"| {_show(summary['agree_png_frame'])} | {_show(summary['agree_jpeg_png'])} "
            f"| {_show(summary['success_reference'])} | {_show(summary['success_frame'])} "
            f"| {_show(summary['presence_agree'])} |"
        )
    return lines


def render_section(report: dict[str, Any]) -> str:
    """docs/results.md's sampling section from a report."""
    frame = report["frame"]
    sent = "PNG" if frame["jpeg_quality"] is None else f"JPEG quality {frame['jpeg_quality']}"
    variant = FrameSpec(**frame) != CAMERA_FRAME
    votes = int(report.get("votes", 1))
    title = "## Sampling robustness (camera frames)"
    if variant:
        title = "### Sampling robustness: a variant frame, to tell the causes apart"
    elif votes > 1:
        title = f"### Sampling robustness with the shift vote (`votes = {votes}`)"
    voted = (
        f" Every picture, the reference too, is sent with `votes = {votes}` (the shift vote: "
        f"{votes} copies of the model input shifted by a few pixels, maskgrasp.vote)."
        if votes > 1
        else ""
    )
    lines = [
        title,
        "",
        f"Generated by `{report['generated_by']}` on {report['date']}: "
        f"{report.get('model_card', report['model'])}, presence threshold "
        f"{report['presence_threshold']}.",
        "",
        f"Each test image (416²) is resized to {frame['resized']} × {frame['resized']} (area "
        f"resampling), centred in a {frame['width']} × {frame['height']} frame of its border "
        f"colour and sent as {sent} through the service's pipeline (bench/served.py); its "
        "top-1 grasp, mapped back to 416² pixels, is compared with the top-1 of the 416² "
        "picture sent as PNG by the official criterion (angle ≤ 30°, IoU > 0.25). Agreement is "
        'over present prompts ("frame as sent vs as PNG": the two encodings of the same '
        "frame against each other), the found / not found agreement over all prompts at the "
        "shipped threshold (the top-1 is taken with the presence gate open). Target: "
        f"agreement ≥ 0.90.{voted} Brackets: 95% bootstrap intervals.",
        "",
        *table_lines(report),
    ]
    if "H_reference" in report:
        lines += [
            "",
            f"H from these top-1 successes: {report['H_reference']:.3f} on the 416² PNG, "
            f"{report['H_frame']:.3f} on the frame as sent.",
        ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.sampling", description=__doc__)
    parser.add_argument("--model", help="exported folder (models/NAME)")
    parser.add_argument("--data", type=Path, help="folder with seen/ and unseen/")
    parser.add_argument("--limit", type=int, help="first N prompts of each split (default: all)")
    parser.add_argument("--resized", type=int, default=CAMERA_FRAME.resized)
    parser.add_argument("--frame-width", type=int, default=CAMERA_FRAME.width)
    parser.add_argument("--frame-height", type=int, default=CAMERA_FRAME.height)
    parser.add_argument(
        "--jpeg-quality", type=int, default=CAMERA_FRAME.jpeg_quality, help="0: send PNG"
    )
    parser.add_argument("--votes", type=int, default=1, help="the request option `votes`")
    parser.add_argument("--json", type=Path, help="write the report here")
    parser.add_argument("--markdown", type=Path, help="write the section into this file")
    parser.add_argument("--section", default="sampling", help="its name there (a variant's own)")
    parser.add_argument("--from-json", type=Path, help="render a written report, run nothing")
    parser.add_argument("--progress", action="store_true")
    args = parser.parse_args(argv)
    if args.from_json:
        report = json.loads(args.from_json.read_text())
        written = time.gmtime(args.from_json.stat().st_mtime)
        report.setdefault("date", time.strftime("%Y-%m-%d %H:%M UTC", written))
    else:
        if not args.model or not args.data:
            parser.error("--model and --data are required (or --from-json)")
        spec = FrameSpec(
            args.resized, args.frame_width, args.frame_height, args.jpeg_quality or None
        )
        report = run(args.model, args.data, args.limit, spec, args.progress, args.votes)
        command = f"python -m bench.sampling --model {args.model} --data {args.data}"
        if args.limit is not None:
            command += f" --limit {args.limit}"
        if args.votes > 1:
            command += f" --votes {args.votes}"
        if spec != CAMERA_FRAME:
            command += (
                f" --resized {spec.resized} --frame-width {spec.width}"
                f" --frame-height {spec.height} --jpeg-quality {spec.jpeg_quality or 0}"
            )
        report["generated_by"] = command
        report["date"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    print("\n".join(table_lines(report)))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    if args.markdown:
        write_section(args.markdown, args.section, render_section(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
