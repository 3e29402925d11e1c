"""Camera simulation: how a frame's sampling and sensor change the picture, before the letterbox.

A robot's frame reaches the model through a camera (exposure, white balance, blur, sensor noise),
often a JPEG encoder, and a resampling from whatever resolution it was taken at. The model was
only ever shown one resampling of one kind of picture, so small changes of any of these flipped
its near-tied top proposals. `simulate_camera` draws one such chain per training view, at source
resolution, and moves masks and grasps with the resize:

    resize to a random scale (area, bilinear or bicubic) -> optional pad to a 4:3 frame with the
    border colour -> exposure (gamma) and white balance -> Gaussian blur -> sensor noise -> JPEG
    at a random quality

The geometric augmentation (flip, rotation, zoom) and the letterbox into the model input stay in
maskgrasp.data.items.make_item. ``python -m maskgrasp.data.augment OUT.png`` writes a strip of
simulated views of one scene.
"""

from __future__ import annotations

import functools
import sys
from dataclasses import dataclass

import cv2
import numpy as np

INTERPOLATIONS = (cv2.INTER_AREA, cv2.INTER_LINEAR, cv2.INTER_CUBIC)


@dataclass(frozen=True)
class CameraSimulation:
    enabled: bool = True
    # Source side after resizing, as a factor of the original (416 px scenes: ~230..670 px).
    scale: tuple[float, float] = (0.55, 1.6)
    # Share of views padded to a 4:3 frame with their border colour (as a 640x480 camera frame).
    pad_probability: float = 0.3
    gamma: tuple[float, float] = (0.7, 1.4)
    white_balance: float = 0.08  # per-channel gain in 1 ± this
    blur_probability: float = 0.3
    blur_sigma: tuple[float, float] = (0.3, 1.2)  # in pixels of the resized frame
    noise_probability: float = 0.5
    noise_sigma: tuple[float, float] = (1.0, 6.0)  # in 0..255 levels
    jpeg_probability: float = 0.8
    jpeg_quality: tuple[int, int] = (60, 95)


def _jpeg(image: np.ndarray, quality: int) -> np.ndarray:
    ok, encoded = cv2.imencode(
        ".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
    )
    decoded = cv2.imdecode(encoded, cv2.IMREAD_COLOR) if ok else None
    if decoded is None:
        raise RuntimeError("JPEG round trip failed")
    return cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB)


@functools.cache
def _noise_table() -> np.ndarray:
    """Unit Gaussian noise, int16 in 1/64 steps [512,512,3]: views crop it at a random offset
    (drawn from the view's own generator, so views stay deterministic) instead of drawing
    millions of fresh samples per picture."""
    table = np.random.default_rng(20261215).standard_normal((512, 512, 3), dtype=np.float32)
    return np.rint(table * 64).astype(np.int16)


def _sensor_noise(shape: tuple[int, ...], sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Gaussian noise of `sigma` levels for a [H,W,3] picture, as int16."""
    table = _noise_table()
    height, width = shape[:2]
    reps = (-(-height // table.shape[0]) + 1, -(-width // table.shape[1]) + 1, 1)
    tiled = np.tile(table, reps) if reps[:2] != (1, 1) else table
    top = int(rng.integers(tiled.shape[0] - height + 1))
    left = int(rng.integers(tiled.shape[1] - width + 1))
    crop = tiled[top : top + height, left : left + width].astype(np.float32)
    return np.rint(crop * (sigma / 64.0)).astype(np.int16)


def simulate_camera(
    image: np.ndarray,
    instance_ids: np.ndarray,
    grasps: np.ndarray,
    rng: np.random.Generator,
    camera: CameraSimulation,
    background: int = 255,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RGB uint8 [H,W,3], an instance-id map uint8 [H,W] (`background` off objects) and grasps
    [G,>=5] -> the same through one camera.

    Grasp columns beyond the fifth (tags such as object and part ids) are carried unchanged.
    """
    if not camera.enabled:
        return image, instance_ids, grasps
    height, width = image.shape[:2]
    factor = float(rng.uniform(*camera.scale))
    new_width, new_height = max(8, round(width * factor)), max(8, round(height * factor))
    interpolation = INTERPOLATIONS[int(rng.integers(len(INTERPOLATIONS)))]
    picture = cv2.resize(image, (new_width, new_height), interpolation=interpolation)
    ids = cv2.resize(instance_ids, (new_width, new_height), interpolation=cv2.INTER_NEAREST)
    scale_x, scale_y = new_width / width, new_height / height
    moved = grasps.astype(np.float64).copy()
    # Continuous pixel coordinates: a uniform scale maps x to x * s (pixel i covers [i, i+1)).
    moved[:, 0] *= scale_x
    moved[:, 1] *= scale_y
    moved[:, 2:4] *= 0.5 * (scale_x + scale_y)

    if rng.random() < camera.pad_probability:
        frame_height = max(new_height, round(new_width * 3 / 4))
        frame_width = max(new_width, round(frame_height * 4 / 3))
        top = int(rng.integers(frame_height - new_height + 1))
        left = int(rng.integers(frame_width - new_width + 1))
        border = [int(v) for v in np.median(picture[[0, -1]].reshape(-1, 3), axis=0)]
        padding = (top, frame_height - new_height - top, left, frame_width - new_width - left)
        picture = cv2.copyMakeBorder(picture, *padding, cv2.BORDER_CONSTANT, value=border)
        ids = cv2.copyMakeBorder(ids, *padding, cv2.BORDER_CONSTANT, value=background)
        moved[:, 0] += left
        moved[:, 1] += top

    # Exposure (gamma) and white balance as one lookup table per channel.
    gamma = float(rng.uniform(*camera.gamma))
    gains = 1.0 + rng.uniform(-camera.white_balance, camera.white_balance, size=3)
    levels = (np.arange(256, dtype=np.float64) / 255.0) ** gamma
    table = np.clip(np.rint(levels[:, None] * gains[None, :] * 255.0), 0, 255).astype(np.uint8)
    picture = cv2.LUT(picture, table.reshape(256, 1, 3))
    if rng.random() < camera.blur_probability:
        picture = cv2.GaussianBlur(picture, (0, 0), float(rng.uniform(*camera.blur_sigma)))
    if rng.random() < camera.noise_probability:
        noise = _sensor_noise(picture.shape, float(rng.uniform(*camera.noise_sigma)), rng)
        picture = np.clip(picture.astype(np.int16) + noise, 0, 255).astype(np.uint8)
    if rng.random() < camera.jpeg_probability:
        picture = _jpeg(
            picture, int(rng.integers(camera.jpeg_quality[0], camera.jpeg_quality[1] + 1))
        )
    return picture, ids, moved.astype(grasps.dtype)


if __name__ == "__main__":
    from maskgrasp.data.scene import generate_scene

    scene = generate_scene(0, "seen", 0)
    generator = np.random.default_rng(0)
    strip = []
    for _view in range(4):
        picture, _ids, _grasps = simulate_camera(
            scene.image,
            np.zeros(scene.image.shape[:2], np.uint8),
            np.zeros((0, 5)),
            generator,
            CameraSimulation(),
        )
        strip.append(cv2.resize(picture, (320, 240)))
    cv2.imwrite(
        sys.argv[1] if len(sys.argv) > 1 else "camera.png",
        cv2.cvtColor(np.concatenate(strip, axis=1), cv2.COLOR_RGB2BGR),
    )
