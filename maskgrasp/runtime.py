"""Self-check of an exported model folder from the command line (maskgrasp.pipeline does the work).

    python -m maskgrasp.runtime models/default "the red mug" [image.jpg] [--top-k 5] \
        [--votes 1,4,8 --repeats 20]

Verifies and opens the folder (maskgrasp.card, maskgrasp.sessions), decodes the picture with
the training decoder (maskgrasp.imageio; a grey 640 × 480 frame when none is given), runs the
stages once through GraspPipeline and prints the warm-up times, the answer and its timing.
With several `--votes` (the shift vote, maskgrasp.vote) or `--repeats`, each vote count is run
`repeats` times, the counts interleaved, and the median model and postprocess times printed
beside their ratio to the first count's.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from maskgrasp import imageio
from maskgrasp.pipeline import GraspPipeline, Query, RequestOptions
from maskgrasp.pipeline_types import MODEL, POSTPROCESS


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m maskgrasp.runtime", description=__doc__)
    parser.add_argument("model_dir")
    parser.add_argument("prompt")
    parser.add_argument("image", nargs="?")
    parser.add_argument("--top-k", type=int, default=5)
    parser.add_argument("--votes", default="1", help="vote counts, comma-separated (e.g. 1,4,8)")
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args(argv)
    counts = [int(value) for value in args.votes.split(",")]
    pipeline = GraspPipeline(args.model_dir)
    if args.image:
        picture = imageio.read_image(args.image)
    else:
        picture = np.full((480, 640, 3), (90, 120, 150), np.uint8)
    frames = {count: pipeline.prepare(picture, count) for count in counts}
    print("provider", pipeline.provider, "warmup", pipeline.warmup())
    options = RequestOptions(top_k=args.top_k)
    times: dict[int, list[dict[str, float]]] = {count: [] for count in counts}
    for _ in range(max(1, args.repeats)):
        for count in counts:
            answers, timing = pipeline.run([Query(frames[count], [args.prompt], options)])
            times[count].append(timing)
    result = answers[0][0]  # the last run's: the last vote count
    first = float(np.median([timing[MODEL] for timing in times[counts[0]]]))
    for count in counts:
        model = float(np.median([timing[MODEL] for timing in times[count]]))
        post = float(np.median([timing[POSTPROCESS] for timing in times[count]]))
        print(
            f"votes {count}: model {model:.1f} ms ({model / first:.2f}x votes {counts[0]}), "
            f"postprocess {post:.1f} ms, median of {len(times[count])}"
        )
    print(f"found={result.found} presence={result.presence:.3f} (votes {counts[-1]})")
    for grasp, score in zip(result.grasps, result.scores, strict=True):
        print(f"  score {score:.3f} grasp {np.round(grasp, 2).tolist()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
