"""The MaskGrasp configuration dataclass, saved inside every checkpoint.

Every field has a default that reproduces the reference model; a training recipe
(configs/*.toml, section [model]) overrides some of them. Run nothing here: import
`MaskGraspConfig` and pass it to `maskgrasp.model.maskgrasp.MaskGrasp`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any


@dataclass
class MaskGraspConfig:
    # Input: square RGB side S in pixels (images are letterboxed to S x S).
    input_size: int = 224
    # Backbone: MobileNetV2 width 1.0; ImageNet weights from the offline package when present.
    pretrained_backbone: bool = True
    # Frozen in the grasp stage (it belongs to the segmentation extractor; see docs/architecture.md).
    freeze_backbone: bool = True
    # Whether segmentation pre-training also fine-tunes the backbone. False keeps the ImageNet
    # backbone fixed in both stages (the extractor is then ImageNet features + a head trained on
    # masks), which makes pre-training several times cheaper on CPU.
    segmentation_trains_backbone: bool = True
    # The proposal head works at stride 4 (56 x 56 cells at 224): the benchmark's grasps are
    # ~12 x 5 px, so a stride-8 cell is coarser than the IoU tolerance. Segmentation: stride 8.
    feature_stride: int = 4
    # Channels of the proposal head's neck (the map the grasp-region features are sampled from).
    proposal_channels: int = 96
    # Channels of the stride-4 refinement (the map the dense predictions and the grasp-region
    # features come from at stride 4); None = proposal_channels. Fewer channels make the
    # grasp stage's step cheaper: the stride-4 maps are 4x the stride-8 cells, and their
    # convolutions, BatchNorm and ReLU are memory-bound on CPU (docs/training.md).
    stride4_channels: int | None = None
    # Channels of the segmentation features F^seg and size of the instance embedding.
    segmentation_channels: int = 64
    instance_embedding_dim: int = 8
    # How the top-M proposals are picked from the dense map (docs/architecture.md, "Proposals"):
    # 1 = 3x3 local peaks of the graspability logit (a cell next to a stronger one is dropped,
    # which loses neighbouring grasps closer than ~2 cells); 2 = a cell is dropped only when a
    # stronger neighbour predicts the same grasp (centre within `proposal_duplicate_tolerance`
    # of its opening and jaw, angle within 30 degrees). Same weights either way.
    proposal_version: int = 1
    proposal_duplicate_tolerance: float = 0.35
    # Number of grasp proposals M kept in-graph (local-peak test + top-k).
    num_proposals: int = 64
    # Reference length (pixels) for the log-width / log-height regression.
    size_reference: float = 16.0
    # RoI sampling grid inside each rotated rectangle (along w, along h) and how much
    # larger than the rectangle the sampled window is (context around the fingers).
    roi_grid: tuple[int, int] = (4, 4)
    roi_context_scale: float = 1.5
    # Token width d and heads of the mask-guided attention.
    model_dim: int = 128
    num_heads: int = 4
    # Width of the frozen text encoder's token embeddings (384 for all-MiniLM-L6-v2).
    text_dim: int = 384
    # Self-attention layers over the fused proposal tokens in the grasping module, so that a
    # proposal can be compared with the others ("the left cup").
    context_layers: int = 1
    dropout: float = 0.0
    # Object tokens (maskgrasp/model/object_tokens.py): each proposal also reads its whole
    # object, pooled over the soft instance mask the segmentation head predicts around it.
    object_tokens: bool = False
    # Grasp quality (maskgrasp/model/grasp_quality.py): a prompt-free logit per proposal, "is
    # this rectangle a good grasp of whatever it lies on", added to the score as log σ(q) and
    # taught by every object's grasps (loss.quality_weight), not only the target's.
    grasp_quality: bool = False
    # Whether the quality head reads F^vis detached (a probe: its loss does not reshape the
    # tokens the scorer shares) or trains F^vis with it.
    grasp_quality_detached: bool = False
    # Ablation switch: without segmentation features (F^seg, z^seg and L_cor disappear).
    use_segmentation: bool = True
    # Experimental settings a recipe names explicitly ([model.config.extra]); any other key
    # this dataclass does not know is an error (from_dict), never kept silently.
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> MaskGraspConfig:
        """A config from a checkpoint, card or recipe dict; unknown keys are an error."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"MaskGraspConfig has no fields {unknown}")
        kwargs = dict(values)
        if "roi_grid" in kwargs:
            kwargs["roi_grid"] = tuple(kwargs["roi_grid"])
        return cls(**kwargs)
