"""Photographic tables and backdrops for generator v2, from photos that ship inside a package.

The photos are scikit-image's bundled sample images (``skimage/data/*.png|jpg`` inside the
wheel, pinned in the ``[train]`` extra): read straight from the installed package folder with
OpenCV, so nothing is downloaded and skimage itself is never imported. Textures (brick,
gravel, grass, the moon's regolith as concrete, a stained tissue section as patterned cloth,
the Hubble deep field as dark stone) become table tops: a random crop, turn, mirror and scale,
and grey ones a random material colour. Photos without objects (a brick wall, grass, gravel,
the moon, the deep field) fill what a tilted camera sees beyond the table's far edge; a
handwritten page lies on some tables as flat clutter. Bins are drawn on the table top. The
real-frame check set's photos (data_real/) are never used.

Run ``python -m maskgrasp.data.backgrounds OUT.png`` for a sheet of tables.
"""

from __future__ import annotations

import functools
import importlib.util
import sys
from pathlib import Path

import cv2
import numpy as np

from maskgrasp.data.render import background as procedural_table

# kind for the caption → (file, grey: recoloured with a material colour)
TABLE_PHOTOS: dict[str, tuple[str, bool]] = {
    "brick": ("brick.png", True),
    "granite": ("gravel.png", True),
    "grass": ("grass.png", True),
    "concrete": ("moon.png", True),
    "patterned cloth": ("ihc.png", False),
    "dark stone": ("hubble_deep_field.jpg", False),
}
# Photos that show none of the categories (coffee.png's cup and spoon, the garage's cardboard
# boxes would be unlabelled objects a prompt may name). The photos of the real-frame check set
# (data_real/: astronaut, camera, chelsea, coffee, rocket) stay out of training altogether.
BACKDROP_PHOTOS = ("brick.png", "grass.png", "gravel.png", "hubble_deep_field.jpg", "moon.png")
# Not page.png: its printed text says "markers", an Unseen category's name.
PAPER_PHOTOS = ("text.png",)
# Material colours for grey textures (RGB): stone, terracotta, paint, ...
MATERIALS = np.array(
    [[200, 190, 175], [170, 90, 60], [120, 120, 125], [215, 210, 200], [90, 110, 80],
     [150, 130, 100], [80, 80, 90], [190, 160, 120], [110, 130, 160]], np.float32,
)  # fmt: skip
PHOTO_TABLE_PROBABILITY = 0.7
PAPER_PROBABILITY = 0.25
BIN_NAMES = ("bin", "crate", "storage bin")


def photo_dir() -> Path:
    """The folder of scikit-image's bundled sample images (no download, no skimage import)."""
    spec = importlib.util.find_spec("skimage")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("generator v2 needs scikit-image (pip install '.[train]')")
    return Path(next(iter(spec.submodule_search_locations))) / "data"


@functools.cache
def photo(name: str) -> np.ndarray:
    """A bundled photo as uint8 RGB [H, W, 3] (read once per process, read-only)."""
    path = photo_dir() / name
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise RuntimeError(f"{path}: missing or unreadable (scikit-image's sample images)")
    rgb = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    rgb.flags.writeable = False
    return rgb


def _crop(rng: np.random.Generator, image: np.ndarray, height: int, width: int) -> np.ndarray:
    """A random crop of `image` (random scale, transpose, mirror) as float32 height × width."""
    turn = rng.random() < 0.5
    rows, cols = image.shape[:2]
    if turn:
        rows, cols = cols, rows
    scale = rng.uniform(0.45, 1.0)
    crop_h = max(16, int(min(rows, cols * height / width) * scale))
    crop_w = max(16, int(crop_h * width / height))
    y0 = int(rng.integers(0, rows - crop_h + 1))
    x0 = int(rng.integers(0, cols - crop_w + 1))
    if turn:
        crop = image[x0 : x0 + crop_w, y0 : y0 + crop_h].transpose(1, 0, 2)
    else:
        crop = image[y0 : y0 + crop_h, x0 : x0 + crop_w]
    if rng.random() < 0.5:
        crop = crop[::-1]
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
    interpolation = cv2.INTER_AREA if crop_h > height else cv2.INTER_LINEAR
    resized = cv2.resize(np.ascontiguousarray(crop), (width, height), interpolation=interpolation)
    return resized.astype(np.float32)


def table_top(rng: np.random.Generator, size: int) -> tuple[str, np.ndarray]:
    """A table top (float32 [size, size, 3]): 70% a photo texture, else a v1 procedural one."""
    if rng.random() >= PHOTO_TABLE_PROBABILITY:
        return procedural_table(rng, size)
    kind = str(rng.choice(list(TABLE_PHOTOS)))
    name, grey = TABLE_PHOTOS[kind]
    texture = _crop(rng, photo(name), size, size)
    if grey:
        luminance = cv2.cvtColor(texture, cv2.COLOR_RGB2GRAY)[..., None] / np.float32(255)
        contrast = rng.uniform(0.5, 1.1)
        shade = 1.0 + contrast * (luminance - luminance.mean())
        texture = shade * MATERIALS[rng.integers(len(MATERIALS))] * rng.uniform(0.85, 1.15)
    else:
        texture = texture * rng.uniform(0.85, 1.15, size=3).astype(np.float32)
    return kind, texture.clip(0, 255).astype(np.float32)


def backdrop(rng: np.random.Generator, size: int) -> np.ndarray:
    """What lies beyond the table: a crop of a bundled scene photo, float32 [size, size, 3]."""
    name = str(rng.choice(BACKDROP_PHOTOS))
    return _crop(rng, photo(name), size, size) * np.float32(rng.uniform(0.6, 1.0))


def lay_paper(rng: np.random.Generator, table: np.ndarray) -> None:
    """A handwritten page lying flat on the table (clutter nobody asks for), drawn in place."""
    size = table.shape[0]
    page = _crop(rng, photo(str(rng.choice(PAPER_PHOTOS))), 110, 85)
    centre = rng.uniform(0.15 * size, 0.85 * size, size=2)
    angle = np.deg2rad(rng.uniform(0, 360))
    cos_a, sin_a = np.cos(angle), np.sin(angle)
    rotation = np.array([[cos_a, sin_a], [-sin_a, cos_a]])  # about the page's centre
    shift = centre - rotation @ np.array([42.5, 55.0])
    turn = np.concatenate([rotation, shift[:, None]], axis=1)
    warped = cv2.warpAffine(page, turn, (size, size), flags=cv2.INTER_LINEAR)
    cover = cv2.warpAffine(np.ones((110, 85), np.float32), turn, (size, size))
    table *= 1 - cover[..., None]
    table += warped * cover[..., None]


def draw_bin(rng: np.random.Generator, table: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """A shallow bin drawn on the table around `centre`; returns its inner floor corners [4, 2]."""
    size = table.shape[0]
    half = rng.uniform(70, 105, size=2)
    angle = float(rng.uniform(-0.4, 0.4))
    wall = float(rng.uniform(7, 12))
    colour = rng.uniform(40, 220, size=3).astype(np.float32)

    def box(half_x: float, half_y: float) -> np.ndarray:
        corners = np.array([[-half_x, -half_y], [half_x, -half_y], [half_x, half_y],
                            [-half_x, half_y]])  # fmt: skip
        rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        return corners @ rotation.T + centre

    outer, inner = box(*half), box(half[0] - wall, half[1] - wall)
    fill = np.zeros((size, size), np.uint8)
    cv2.fillPoly(fill, [np.round(outer - 0.5).astype(np.int32)], 1)
    floor = np.zeros((size, size), np.uint8)
    cv2.fillPoly(floor, [np.round(inner - 0.5).astype(np.int32)], 1)
    # The floor is in the walls' shade: darker towards the walls (a cheap ambient occlusion).
    depth = cv2.GaussianBlur(floor.astype(np.float32), (0, 0), wall)
    rim = (fill == 1) & (floor == 0)
    table[rim] = colour * 1.1
    floor_colour = colour * (0.55 + 0.3 * depth[..., None])
    np.copyto(table, floor_colour, where=floor[..., None] == 1)
    return inner


if __name__ == "__main__":
    demo_rng = np.random.default_rng(0)
    tiles = []
    for _ in range(8):
        kind, top = table_top(demo_rng, 208)
        tiles.append(top)
    sheet = np.concatenate(
        [np.concatenate(tiles[:4], axis=1), np.concatenate(tiles[4:], axis=1)], axis=0
    )
    output = sys.argv[1] if len(sys.argv) > 1 else "tables_v2.png"
    cv2.imwrite(output, cv2.cvtColor(sheet.clip(0, 255).astype(np.uint8), cv2.COLOR_RGB2BGR))
    print("wrote", output)
