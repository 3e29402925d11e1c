"""Image → model input: the one resampling used by training, evaluation and the service.

numpy + OpenCV, no torch, so `maskgrasp.pipeline` (and the service) import it too. A model
answers best on inputs resampled exactly as in training; an earlier runtime that resized with
Pillow's antialiased filter instead changed the top-1 grasp on ~45% of test prompts against
the same checkpoint (bench.quantization), so the pipeline calls this module.

The input is an affine warp of the source image (`cv2.warpAffine`, bilinear, borders
replicated) by a 3×3 source→input matrix in the continuous pixel coordinates of
maskgrasp.geometry (pixel i covers [i, i+1)). Without augmentation the matrix is the letterbox
scale and offset (into the S×S square, or for models whose card says `resize: "frame"` into an
input S tall and as wide as the picture needs: geometry.Letterbox); training composes flips,
rotations and zooms into it
(maskgrasp.data.dataset). `cv2.INTER_AREA` is not a warpAffine mode (OpenCV falls back to
bilinear), so the warp itself never antialiases. `prefilter` can: a Gaussian blur of the source
before a downscaling warp, sigma = c / scale source pixels (the card's `preprocess.antialias` c;
0 = none; from sigma ≥ REDUCE_FROM whole blocks are averaged first, so a 4K frame costs ~1/7
of a full-size blur). Without it a 416² picture and the same scene in a 640×480 frame alias
differently in the downscale, and the model's near-tied top grasps follow the aliasing
(docs/results.md).

    python -m maskgrasp.preprocess IMAGE [frame] [ANTIALIAS]   # the input's shape and statistics
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from maskgrasp.geometry import SQUARE, Letterbox

FloatArray = NDArray[np.float32]
# OpenCV samples at integer pixel centres; our coordinates put pixel centres at i + 0.5.
_HALF_PIXEL = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.5], [0.0, 0.0, 1.0]])
RESAMPLING = "cv2.warpAffine bilinear, border replicate, half-pixel centres"
NO_ANTIALIAS = 0.0
REDUCE_FROM = 2.0  # prefilter sigma (source pixels) from which whole blocks are averaged first


def prefilter(image: NDArray[Any], scale: float, antialias: float) -> tuple[NDArray[Any], int]:
    """The source picture as the warp at `scale` (input pixels per source pixel) should see it:
    blurred with sigma = `antialias` / `scale` source pixels when the warp downscales, else
    unchanged (the same array). Returns (picture, reduction): from sigma ≥ REDUCE_FROM most of
    the blur is an exact average of `reduction`² blocks (OpenCV's area resize by a whole factor,
    the last row and column replicated to whole blocks), the rest a Gaussian of the reduced
    picture, so a 4K frame costs a fraction of a full-size blur (docs/results.md); the warp
    takes the reduced picture through `letterbox_matrix(..., reduction)` or `reduced`."""
    if antialias < 0:
        raise ValueError(f"antialias must be >= 0, got {antialias}")
    if antialias == 0 or scale >= 1:
        return image, 1
    sigma = antialias / scale
    image = np.ascontiguousarray(image)
    if sigma < REDUCE_FROM:
        return cv2.GaussianBlur(image, (0, 0), sigma), 1
    reduction = int(sigma)
    height, width = image.shape[:2]
    extra_rows, extra_columns = -height % reduction, -width % reduction
    if extra_rows or extra_columns:
        image = cv2.copyMakeBorder(image, 0, extra_rows, 0, extra_columns, cv2.BORDER_REPLICATE)
    size = ((width + extra_columns) // reduction, (height + extra_rows) // reduction)
    small = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    # Variances in source pixels²: the block average adds (f² − 1)/12, bilinear sampling of the
    # f-times coarser grid about (f² − 1)/6 more; the residual Gaussian makes up the rest.
    residual = np.sqrt(sigma**2 - (reduction**2 - 1) / 4) / reduction
    return cv2.GaussianBlur(small, (0, 0), residual), reduction


def reduced(matrix: NDArray[np.float64], reduction: int) -> NDArray[np.float64]:
    """A source→input matrix for the picture `prefilter` reduced by `reduction`."""
    return matrix @ np.diag([float(reduction), float(reduction), 1.0])


def letterbox_matrix(
    box: Letterbox, image_width: int, image_height: int, reduction: int = 1
) -> NDArray[np.float64]:
    """3×3 matrix taking the `image_width`×`image_height` picture into `box`'s input square.

    The picture is always decoded at full size (maskgrasp.imageio: no reduced-scale decode), so
    it must be the `box.width`×`box.height` picture the letterbox was fitted to, or that picture
    reduced by `prefilter` (`reduction` > 1: each side rounded up to whole blocks).
    """
    expected = (-(-box.width // reduction), -(-box.height // reduction))
    if (image_width, image_height) != expected:
        raise ValueError(
            f"a {image_width}x{image_height} picture for a letterbox of {box.width}x{box.height}"
            + (f" reduced by {reduction}" if reduction > 1 else "")
        )
    matrix = np.array([[box.scale, 0.0, box.pad_x], [0.0, box.scale, box.pad_y], [0.0, 0.0, 1.0]])
    return reduced(matrix, reduction)


def pixel_centre_warp(matrix: NDArray[np.float64]) -> NDArray[np.float64]:
    """Our continuous-coordinate matrix → the 2×3 matrix OpenCV's warp functions expect."""
    return (np.linalg.inv(_HALF_PIXEL) @ matrix @ _HALF_PIXEL)[:2]


def warp_image(
    image: NDArray[Any], matrix: NDArray[np.float64], width: int, height: int | None = None
) -> FloatArray:
    """RGB uint8 [H,W,3] → float32 [Hi,Wi,3] in 0..255 (Hi = Wi = `width` unless `height`
    is given), resampled as in training."""
    return _warp(image, matrix, width, width if height is None else height).astype(np.float32)


def _warp(
    image: NDArray[Any], matrix: NDArray[np.float64], width: int, height: int
) -> NDArray[Any]:
    """The warp into a `width`×`height` input, in the image's own dtype (uint8 in, uint8 out)."""
    return cv2.warpAffine(
        np.ascontiguousarray(image),
        pixel_centre_warp(matrix),
        (width, height),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )


def normalise(pixels: FloatArray, mean: NDArray[Any], std: NDArray[Any]) -> FloatArray:
    """[H,W,3] in 0..255 → ImageNet-normalised channels-first [3,H,W] float32."""
    scaled = (pixels / 255.0 - np.asarray(mean, np.float32)) / np.asarray(std, np.float32)
    return np.ascontiguousarray(scaled.transpose(2, 0, 1), dtype=np.float32)  # [3,H,W]


@functools.lru_cache(maxsize=8)
def _lookup_table(mean: tuple[float, ...], std: tuple[float, ...]) -> FloatArray:
    """`normalise` of every uint8 value, per channel: [3,256] float32, computed by `normalise`
    itself (the same float32 operations), so a lookup equals it bit for bit."""
    values = np.repeat(np.arange(256, dtype=np.float32)[None, :, None], 3, axis=2)  # [1,256,3]
    table = normalise(values, np.asarray(mean, np.float32), np.asarray(std, np.float32))
    return np.ascontiguousarray(table[:, 0, :])  # [3,256]


def normalise_uint8(pixels: NDArray[np.uint8], mean: NDArray[Any], std: NDArray[Any]) -> FloatArray:
    """`normalise(pixels.astype(float32), mean, std)` for uint8 [H,W,3], by table lookup: the
    same values bit for bit at ~1/7 of the time (numpy's per-pixel broadcast over 3 channels is
    slow; the service spends this on every request)."""
    table = _lookup_table(
        tuple(np.asarray(mean, np.float32).tolist()), tuple(np.asarray(std, np.float32).tolist())
    )
    planes = cv2.split(np.ascontiguousarray(pixels))
    # Each plane looked up straight into its channel of the output (no np.stack copy).
    output = np.empty((3, *pixels.shape[:2]), dtype=np.float32)
    for channel, plane in enumerate(planes):
        cv2.LUT(plane, table[channel], dst=output[channel])
    return output


def model_input(
    image: NDArray[Any],
    size: int,
    mean: NDArray[Any],
    std: NDArray[Any],
    resize: str = SQUARE,
    antialias: float = NO_ANTIALIAS,
) -> tuple[FloatArray, Letterbox]:
    """RGB uint8 [H,W,3] → ([1,3,Hi,Wi] float32, the letterbox of the image).

    The input is S×S for `resize` SQUARE, box.input_height × box.input_width for FRAME. A
    square picture gets the same S×S input either way. Equal bit for bit to training's
    `make_item` (maskgrasp.data.items) with the same `antialias`; uint8 pictures take the
    lookup of `normalise_uint8`."""
    height, width = image.shape[:2]
    box = Letterbox.fit(width, height, size, resize)
    return fitted_inputs(image, [box], mean, std, antialias)[0], box


def fitted_inputs(
    image: NDArray[Any],
    boxes: Sequence[Letterbox],
    mean: NDArray[Any],
    std: NDArray[Any],
    antialias: float = NO_ANTIALIAS,
) -> list[FloatArray]:
    """The picture through each of several letterboxes of one scale (`model_input`'s, or the
    shift vote's copies of it: maskgrasp.vote) → one [1,3,Hi,Wi] input each, all from one
    `prefilter` of the picture."""
    scales = {box.scale for box in boxes}
    if len(scales) != 1:
        raise ValueError(f"one prefilter serves letterboxes of one scale, got {sorted(scales)}")
    source, reduction = prefilter(image, scales.pop(), antialias)
    return [fitted_input(source, box, mean, std, reduction) for box in boxes]


def fitted_input(
    image: NDArray[Any],
    box: Letterbox,
    mean: NDArray[Any],
    std: NDArray[Any],
    reduction: int = 1,
) -> FloatArray:
    """RGB [H,W,3] → [1,3,Hi,Wi] float32 through a given letterbox of the picture (`model_input`'s
    own, or one whose pad is shifted: maskgrasp.vote), already `prefilter`ed at the box's scale
    where the model is fed antialiased (and then reduced by `reduction`)."""
    matrix = letterbox_matrix(box, image.shape[1], image.shape[0], reduction)
    if image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3:
        warped = _warp(image, matrix, box.input_width, box.input_height)  # [Hi,Wi,3]
        return normalise_uint8(warped, mean, std)[None]
    pixels = warp_image(image, matrix, box.input_width, box.input_height)
    return normalise(pixels, mean, std)[None]  # [1,3,Hi,Wi]


if __name__ == "__main__":
    from PIL import Image

    from maskgrasp.data import IMAGENET_MEAN, IMAGENET_STD

    picture = np.asarray(Image.open(sys.argv[1]).convert("RGB"))
    mode = sys.argv[2] if len(sys.argv) > 2 else SQUARE
    strength = float(sys.argv[3]) if len(sys.argv) > 3 else NO_ANTIALIAS
    tensor, letterbox = model_input(
        picture, 224, np.array(IMAGENET_MEAN), np.array(IMAGENET_STD), mode, strength
    )
    print(tensor.shape, f"mean {tensor.mean():.3f} std {tensor.std():.3f}", letterbox)
