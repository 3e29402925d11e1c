"""The qualitative comparison figure: test scenes, their prompts, each model's top grasp.

    python -m bench.figure [--manifest configs/compare.toml] [--out docs/figures/comparison.png]
        [--scenes 4] [--seed 0]

Rows are present prompts drawn (seeded) from the Seen and Unseen test sets of the manifest;
the first column shows the target's ground-truth grasps, then one column per model with its
top-1 grasp: green when it succeeds (angle ≤ 30°, IoU > 0.25), red when not. Jaws are drawn
thick, the opening thin. A model whose presence logit says "absent" is marked so. Entries the
manifest marks `not_trained` have no column.
"""

from __future__ import annotations

import argparse
import textwrap
from pathlib import Path
from typing import Any

import numpy as np

from bench.compare import test_sets
from bench.compare_manifest import DEFAULT_MANIFEST, load_manifest, resolve
from maskgrasp.geometry import corners, to_grasp_anything
from maskgrasp.metrics import grasp_success

SUCCESS_COLOUR, FAILURE_COLOUR, TRUTH_COLOUR = "#22c55e", "#ef4444", "#38bdf8"


def draw_grasp(axis: Any, grasp: np.ndarray, colour: str) -> None:
    points = corners(grasp)[0]  # [4,2] (x, y)
    # Corner edges 1→2 and 3→0 are the jaws (maskgrasp.geometry.corners).
    for start, end, width in ((0, 1, 1.2), (1, 2, 3.0), (2, 3, 1.2), (3, 0, 3.0)):
        axis.plot(*zip(points[start], points[end], strict=True), color=colour, linewidth=width)


def pick_samples(datasets: dict[str, Any], count: int, seed: int) -> list[tuple[str, Any]]:
    """`count` present prompts, alternating Seen and Unseen, seeded."""
    rng = np.random.default_rng(seed)
    chosen: list[tuple[str, Any]] = []
    splits = list(datasets)
    for index in range(count):
        split = splits[index % len(splits)]
        dataset = datasets[split]
        present = [i for i, record in enumerate(dataset.samples) if record.present]
        taken = {raw.sample_id for name, raw in chosen if name == split}
        options = [i for i in present if dataset.samples[i].sample_id not in taken]
        if options:
            chosen.append((split, dataset.raw(int(rng.choice(options)))))
    return chosen


def render(manifest: Path, out: Path, scenes: int, seed: int) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from maskgrasp.predictors import CheckpointPredictor

    data, entries = load_manifest(manifest)
    samples = pick_samples(test_sets(data), scenes, seed)
    predictors = [
        (entry.label, CheckpointPredictor(resolve(data["base"], entry.checkpoint)))
        for entry in entries
        if not entry.not_trained  # no checkpoint to draw
    ]
    columns = 1 + len(predictors)
    figure, axes = plt.subplots(
        len(samples), columns, figsize=(2.6 * columns, 2.9 * len(samples)), squeeze=False
    )
    for row, (split, raw) in enumerate(samples):
        truth_labels = to_grasp_anything(raw.target_grasps)
        axes[row, 0].imshow(raw.image)
        for grasp in raw.target_grasps:
            draw_grasp(axes[row, 0], grasp[None], TRUTH_COLOUR)
        prompt = "\n".join(textwrap.wrap(f"[{split}] “{raw.prompt}”", 30))
        axes[row, 0].set_title(f"ground truth\n{prompt}", fontsize=7)
        for column, (label, predictor) in enumerate(predictors, start=1):
            rects, scores, presence = predictor.predict([raw])[0]
            best = rects[int(np.argmax(scores))]
            success = grasp_success(to_grasp_anything(best)[0], truth_labels)
            axis = axes[row, column]
            axis.imshow(raw.image)
            draw_grasp(axis, best[None], SUCCESS_COLOUR if success else FAILURE_COLOUR)
            verdict = "success" if success else "miss"
            if presence < 0:
                verdict += ", says absent"
            axis.set_title(f"{label}\n{verdict}", fontsize=7)
    for axis in axes.flat:
        axis.set_xticks([])
        axis.set_yticks([])
    figure.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=110)
    plt.close(figure)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m bench.figure", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--manifest", type=Path, default=DEFAULT_MANIFEST)
    parser.add_argument("--out", type=Path, default=Path("docs/figures/comparison.png"))
    parser.add_argument("--scenes", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    print(render(args.manifest, args.out, args.scenes, args.seed))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
