"""How long the generator takes per scene, in memory (what on-the-fly training pays).

    python -m maskgrasp.data.timing [--scenes 200] [--split seen] [--seed 0] [--generator 2.0.0]

renders scenes 0..N-1 of (seed, split) in this one process after one warm-up scene (which
loads the photos) and prints milliseconds per scene, mean and median.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from maskgrasp.data.scene import GENERATORS, generate_scene, generator_version


def time_scenes(seed: int, split: str, scenes: int, version: str) -> np.ndarray:
    """Seconds per scene for scenes 0..scenes-1 (after one untimed warm-up scene)."""
    generate_scene(seed, split, scenes, version=version)
    seconds = []
    for index in range(scenes):
        start = time.perf_counter()
        generate_scene(seed, split, index, version=version)
        seconds.append(time.perf_counter() - start)
    return np.array(seconds)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", type=int, default=200)
    parser.add_argument("--split", choices=("seen", "unseen", "all"), default="seen")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--generator",
        default=None,
        choices=[full.removeprefix("maskgrasp-synth-") for full in GENERATORS],
        help="generator version (default: generate_scene's default)",
    )
    args = parser.parse_args(argv)
    version = generator_version(args.generator)
    seconds = time_scenes(args.seed, args.split, args.scenes, version)
    print(
        f"{version} {args.split}: {args.scenes} scenes, {1000 * seconds.mean():.1f} ms/scene "
        f"mean, {1000 * np.median(seconds):.1f} ms median ({1 / seconds.mean():.1f} scenes/s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
