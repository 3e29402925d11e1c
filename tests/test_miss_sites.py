"""bench.miss_sites: the nearest object within the radius decides a top-1 grasp's site."""

from __future__ import annotations

import numpy as np

from bench.miss_sites import site_of


def _square(x0: int, y0: int) -> np.ndarray:
    mask = np.zeros((100, 100), bool)
    mask[y0 : y0 + 10, x0 : x0 + 10] = True
    return mask


def test_site_of_names_the_nearest_objects_relation_to_the_target() -> None:
    masks = [_square(0, 0), _square(40, 0), _square(0, 40), _square(80, 80)]
    names = ["ladle", "ladle", "wine glass", "mug"]
    assert site_of(np.array([5.0, 5.0]), masks, names, 0, 12.0) == "target object"
    assert site_of(np.array([45.0, 5.0]), masks, names, 0, 12.0) == "twin"
    assert site_of(np.array([5.0, 45.0]), masks, names, 0, 12.0) == "other Unseen object"
    assert site_of(np.array([85.0, 85.0]), masks, names, 0, 12.0) == "other object"
    # 11 px right of the target's last column: within 12 px, not within 5.
    assert site_of(np.array([20.0, 5.0]), masks, names, 0, 12.0) == "target object"
    assert site_of(np.array([20.0, 5.0]), masks, names, 0, 5.0) == "nowhere"
