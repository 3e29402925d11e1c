"""Self-check of an exported model folder from the command line (maskgrasp.pipeline does the work).

    python -m maskgrasp.runtime models/default "the red mug" [image.jpg] [--top-k 5]

Verifies and opens the folder (maskgrasp.card, maskgrasp.sessions), decodes the picture with
the training decoder (maskgrasp.imageio; a grey 640 × 480 frame when none is given), runs the
stages once through GraspPipeline and prints the warm-up times, the answer and its timing.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from maskgrasp import imageio
from maskgrasp.pipeline import GraspPipeline, Query, RequestOptions


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m maskgrasp.runtime", description=__doc__)
    parser.add_argument("model_dir")
    parser.add_argument("prompt")
    parser.add_argument("image", nargs="?")
    parser.add_argument("--top-k", type=int, default=5)
    args = parser.parse_args(argv)
    pipeline = GraspPipeline(args.model_dir)
    if args.image:
        frame = pipeline.prepare(imageio.read_image(args.image))
    else:
        frame = pipeline.prepare(np.full((480, 640, 3), (90, 120, 150), np.uint8))
    print("provider", pipeline.provider, "warmup", pipeline.warmup())
    answers, timing = pipeline.run([Query(frame, [args.prompt], RequestOptions(top_k=args.top_k))])
    result = answers[0][0]
    print(f"found={result.found} presence={result.presence:.3f} timing={timing}")
    for grasp, score in zip(result.grasps, result.scores, strict=True):
        print(f"  score {score:.3f} grasp {np.round(grasp, 2).tolist()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
