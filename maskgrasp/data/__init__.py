"""Data for maskgrasp: synthetic tabletop scenes, the Grasp-Anything(++) reader, checks, stats.

Light on purpose: importing this package loads no torch. The torch datasets live in
``maskgrasp.data.dataset``; ``python -m maskgrasp.data check DIR`` checks a folder,
``python -m maskgrasp.data.synth`` generates one and ``python -m maskgrasp.data.stats DIR``
prints its benchmark statistics. See docs/data.md.
"""

# ImageNet statistics of RGB in 0..1: the backbones are ImageNet-pretrained.
IMAGENET_MEAN: tuple[float, float, float] = (0.485, 0.456, 0.406)
IMAGENET_STD: tuple[float, float, float] = (0.229, 0.224, 0.225)

__all__ = ["IMAGENET_MEAN", "IMAGENET_STD"]
