"""Frozen generators: 1.1.0 (benchmark v1) and 2.0.0 (benchmark v2) keep writing the same scenes.

The test sets are regenerated from seeds (docs/data.md), not stored, so any change to what a
generator produces would silently change its benchmark. The v1 digests were recorded from the
generator before v2 was added (commit 7e19bd7): the CLI's default (`--generator 1.1.0`) and
`generate_scene(..., version="1.1.0")`. The v2 digests were recorded when benchmark v2's test
sets were written (and once more, before any model or figure used v2, when the real-frame check
set's photos left its backgrounds); a change to v2 now needs a new version, not new digests.
Run: pytest tests/test_data_frozen.py
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from maskgrasp.data.scene import Scene, generate_scene
from maskgrasp.data.synth import generate_folder, main

V1 = "1.1.0"
FOLDER_DIGESTS = {
    (1001, "seen"): "c60f198f4741291f3249f46c869092711f7dc9dd94b7a32d82df6ed02ed526d6",
    (2001, "unseen"): "f3211517bda3b99a170bb633bab0bae66a7f10d03309a19cf4886924605864fd",
    (3001, "all"): "057f12131fc1aa19748ae09d1322ffd858bda3fd69d9479024b2a7ad271a0aee",
}
# Training renders scenes in memory (seed 0, split seen); the test sets' later scenes too.
SCENE_DIGESTS = {
    (0, "seen", 0): "8c2d3a13875b80940b70494100ed4a9f24d5e3c0aa8e2be7b1edd60264be091f",
    (0, "seen", 1): "b9e5198e71a9b461c702af4d482750ac6bb2c2132b48b91488fd779ceb688c50",
    (0, "seen", 2): "d5fdfcbfd528a3afe744279080072bd8d5544b516fb195885926d3018e123d2c",
    (0, "seen", 3): "0fefcd2b9470fe4cbfe6d10a0c041b09d35e2e7fb85678e03220c0cf39f286fb",
    (1001, "seen", 417): "e6bdd5c94b8491bb3cdf3b63a7f33060b97f5de36412702757cc5fd48aefd7aa",
    (2001, "unseen", 849): "4b6f71324988170b44fedb0292649959363905edf56a9f9d11a321e66fd53f0c",
    (3001, "all", 5): "e3b0dfd1ba8eee6e412544cbcf66dcc34569c78a1664c5276c4f73080fd6b272",
}

V2_SCENE_DIGESTS = {
    (0, "seen", 0): "01c95bb802b72d98dbda281e8fe15fbdf16683aa4d202ed2dd98d98db9502251",
    (0, "seen", 1): "25261bce8e0bf0954500b44ecb759a3da3bbfbee964f6259b3707b580aa4e4a1",
    (1201, "seen", 599): "387afefe693eeafb035f2e304c6487313ceb18e91b7274187a7219d6ec162733",
    (2201, "unseen", 999): "0ddcd812863340a309ef2e489efa6335f140ba8e7e7effb800d65939bbad56a5",
    (3201, "all", 7): "05ad809867131636bd46b5c4e240cf9e63f172327a2945012aa0fac7ac15890a",
}


def tree_digest(root: Path) -> str:
    """One digest over every file's relative path and bytes (benchmark.json included)."""
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*")):
        if path.is_file():
            digest.update(str(path.relative_to(root)).encode())
            digest.update(hashlib.sha256(path.read_bytes()).digest())
    return digest.hexdigest()


def scene_digest(scene: Scene) -> str:
    """Everything training reads from an in-memory scene: image, masks, grasps, prompts."""
    digest = hashlib.sha256()
    digest.update(scene.scene_id.encode())
    digest.update(scene.image.tobytes())
    digest.update(scene.caption.encode())
    digest.update(scene.table.encode())
    for obj in scene.objects:
        digest.update(obj.category.encode())
        digest.update(obj.colour.encode())
        digest.update(np.packbits(obj.mask).tobytes())
        digest.update(np.ascontiguousarray(obj.grasps).tobytes())
        for part in sorted(obj.part_masks):
            digest.update(part.encode())
            digest.update(np.packbits(obj.part_masks[part]).tobytes())
            digest.update(np.ascontiguousarray(obj.part_grasps[part]).tobytes())
    for prompt in scene.prompts:
        fields = (prompt.text, prompt.category, prompt.object_index, prompt.part)
        digest.update(repr((*fields, prompt.disambiguation)).encode())
    return digest.hexdigest()


@pytest.mark.parametrize(("seed", "split"), list(FOLDER_DIGESTS))
def test_v1_cli_writes_the_recorded_files(tmp_path: Path, seed: int, split: str) -> None:
    # The benchmark-v1 command of docs/data.md, unchanged (no --generator flag).
    out = tmp_path / split
    assert main(["--out", str(out), "--scenes", "3", "--seed", str(seed), "--split", split,
                 "--workers", "1"]) == 0  # fmt: skip
    assert tree_digest(out) == FOLDER_DIGESTS[(seed, split)]


def test_v1_folder_api_with_explicit_version(tmp_path: Path) -> None:
    generate_folder(tmp_path / "v1", scenes=3, seed=1001, split="seen", workers=1, version=V1)
    assert tree_digest(tmp_path / "v1") == FOLDER_DIGESTS[(1001, "seen")]


@pytest.mark.parametrize(("seed", "split", "index"), list(SCENE_DIGESTS))
def test_v1_in_memory_scenes_are_unchanged(seed: int, split: str, index: int) -> None:
    scene = generate_scene(seed, split, index, version=V1)
    assert scene_digest(scene) == SCENE_DIGESTS[(seed, split, index)]


@pytest.mark.parametrize(("seed", "split", "index"), list(V2_SCENE_DIGESTS))
def test_v2_in_memory_scenes_are_unchanged(seed: int, split: str, index: int) -> None:
    scene = generate_scene(seed, split, index, version="2.0.0")
    assert scene_digest(scene) == V2_SCENE_DIGESTS[(seed, split, index)]
