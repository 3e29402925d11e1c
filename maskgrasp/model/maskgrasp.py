"""MaskGrasp: language-driven grasp detection with mask-guided attention (top model).

It only composes the parts, top to bottom:

    image -> Backbone -> ProposalHead -> top-M proposals -> RoI tokens F^vis
                      -> SegmentationHead -> F^seg sampled in each proposal
    text tokens (frozen encoder) -> F^text
    MaskGuidedAttention(F^text, F^vis, F^seg) -> z^text, z^vis, z^seg
    ScoringHead -> one language-conditioned score per proposal + presence

`encode_image` holds everything text-free and `decode` the rest, so the model exports
as two ONNX graphs (docs/interfaces.md). Shapes for every tensor: docs/architecture.md.

    python -m maskgrasp.model.maskgrasp   # builds the default model, prints parameter counts
"""

from __future__ import annotations

from typing import ClassVar, Literal, NamedTuple

import torch
from torch import nn

from maskgrasp.geometry import FRAME
from maskgrasp.model.attention import MaskGuidedAttention
from maskgrasp.model.backbone import TAP_CHANNELS, Backbone
from maskgrasp.model.config import MaskGraspConfig
from maskgrasp.model.grasp_quality import GraspQuality
from maskgrasp.model.object_tokens import ObjectTokens
from maskgrasp.model.proposal_head import GRASPABILITY, ProposalHead, cell_centres
from maskgrasp.model.roi import sample_rectangles
from maskgrasp.model.scoring_head import ScoringHead
from maskgrasp.model.segmentation_head import SEGMENTATION_STRIDE, SegmentationHead
from maskgrasp.text import pool_text

Stage = Literal["segmentation", "grasp"]


class FrozenFeatures(NamedTuple):
    """The grasp stage's fixed inputs: backbone taps at strides 4/8/16/32 and F^seg."""

    taps: list[torch.Tensor]  # [B,24,S/4,S/4], [B,32,S/8,S/8], [B,96,S/16,S/16], [B,320,S/32,S/32]
    segmentation: torch.Tensor | None  # F^seg [B,Cs,S/8,S/8]


GEOMETRY_FEATURES = 7  # x/S, y/S, log w, log h, sin 2a, cos 2a, proposal probability


class MaskGrasp(nn.Module):
    # Every part works on any input height and width (proposals, RoI sampling and the
    # attention grid follow the feature maps), so a camera frame is served as it is, the
    # shorter side at S (maskgrasp.geometry.Letterbox); training stays on S x S squares.
    input_resize: ClassVar[str] = FRAME

    def __init__(self, config: MaskGraspConfig):
        super().__init__()
        self.config = config
        d = config.model_dim
        roi_points = config.roi_grid[0] * config.roi_grid[1]
        self.backbone = Backbone(pretrained=config.pretrained_backbone)
        self.segmentation_head = (
            SegmentationHead(config, TAP_CHANNELS) if config.use_segmentation else None
        )
        self.proposal_head = ProposalHead(config, TAP_CHANNELS)
        self.roi_projection = nn.Linear(self.proposal_head.feature_channels * roi_points, d)
        self.geometry_projection = nn.Linear(GEOMETRY_FEATURES, d)
        self.vision_norm = nn.LayerNorm(d)
        self.segmentation_projection = (
            nn.Sequential(nn.Linear(config.segmentation_channels * roi_points, d), nn.LayerNorm(d))
            if config.use_segmentation
            else None
        )
        self.object_tokens = None
        if config.object_tokens:
            assert config.use_segmentation, "object tokens read the instance segmentation"
            pooled = (
                config.segmentation_channels
                + TAP_CHANNELS[0]
                + TAP_CHANNELS[1]
                + self.proposal_head.feature_channels
            )
            self.object_tokens = ObjectTokens(pooled, d)
        self.text_projection = nn.Sequential(nn.Linear(config.text_dim, d), nn.LayerNorm(d))
        self.attention = MaskGuidedAttention(
            d, config.num_heads, config.use_segmentation, config.dropout
        )
        self.scoring_head = ScoringHead(
            d, config.num_heads, config.use_segmentation, config.context_layers, config.dropout
        )
        self.grasp_quality = GraspQuality(d) if config.grasp_quality else None
        self.stage: Stage = "grasp"
        self.set_stage("grasp")

    # ----------------------------------------------------------------- training stages
    def frozen_modules(self) -> list[nn.Module]:
        """Modules that do not learn in the current stage (kept in eval mode too)."""
        if self.stage == "segmentation":
            learning = {"segmentation_head"}
            if self.config.segmentation_trains_backbone:
                learning.add("backbone")
            return [m for name, m in self.named_children() if name not in learning]
        frozen: list[nn.Module] = []
        if self.config.freeze_backbone:
            frozen.append(self.backbone)
        if self.segmentation_head is not None:
            frozen.append(self.segmentation_head)
        return frozen

    def set_stage(self, stage: Stage) -> None:
        """Segmentation pre-training, or the grasp stage with the extractor frozen."""
        self.stage = stage
        for parameter in self.parameters():
            parameter.requires_grad_(True)
        for module in self.frozen_modules():
            for parameter in module.parameters():
                parameter.requires_grad_(False)
        self.train(self.training)

    def train(self, mode: bool = True) -> MaskGrasp:
        super().train(mode)
        # Frozen BatchNorm statistics must not drift while the rest trains.
        for module in self.frozen_modules():
            module.eval()
        return self

    # ----------------------------------------------------------------- image side
    def encode_segmentation(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        """Segmentation pre-training outputs (no proposals, no text)."""
        assert self.segmentation_head is not None, "use_segmentation=False has no segmentation"
        _, foreground, embeddings = self.segmentation_head(self.backbone(image))
        return {"pred_foreground": foreground, "pred_instance_embedding": embeddings}

    def frozen_features(self, image: torch.Tensor) -> FrozenFeatures:
        """What the grasp stage never trains: the backbone taps and F^seg (None without it).

        The training fast path (maskgrasp/data/pool.py) caches exactly this per view.
        """
        taps = self.backbone(image)
        if self.segmentation_head is None:
            return FrozenFeatures(taps, None)
        return FrozenFeatures(taps, self.segmentation_head.features(taps))

    def encode_image_with_extras(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        return self.encode_frozen_features(self.frozen_features(image))

    def encode_frozen_features(self, frozen: FrozenFeatures) -> dict[str, torch.Tensor]:
        config = self.config
        taps = frozen.taps
        proposal_features, dense = self.proposal_head(taps)  # [B,Cp,Hf,Wf], [B,7,Hf,Wf]
        # [B,M,5], [B,M], [B,M]: top-M cells (config.proposal_version says how), spatial order
        proposal_rects, proposal_logits, cells = self.proposal_head.propose(
            dense, config.num_proposals
        )

        # Token geometry and sampling positions carry no gradient back into the boxes:
        # the scorer must rank proposals, not move them.
        rects = proposal_rects.detach()
        vision_features = sample_rectangles(
            proposal_features,
            rects,
            config.feature_stride,
            config.roi_grid,
            config.roi_context_scale,
        )  # [B,M,Cp*G]
        x, y, w, h, angle = rects.unbind(-1)
        geometry = torch.stack(
            [
                x / config.input_size,
                y / config.input_size,
                torch.log(w / config.size_reference),
                torch.log(h / config.size_reference),
                torch.sin(2.0 * angle),
                torch.cos(2.0 * angle),
                torch.sigmoid(proposal_logits.detach()),
            ],
            dim=-1,
        )  # [B,M,7]
        vision_tokens = self.roi_projection(vision_features) + self.geometry_projection(geometry)
        outputs = {
            "proposal_rects": proposal_rects,
            # Where grasps are likely, on the input's grid: it also tells the decoder that grid
            # (a camera frame's input need not be square) for its attention map.
            "proposal_map": torch.sigmoid(dense[:, GRASPABILITY]),  # [B,Hf,Wf]
            "proposal_logits": proposal_logits,
            "proposal_cells": cells,
            "pred_dense": dense,
        }
        if (
            self.segmentation_head is not None
            and self.segmentation_projection is not None
            and frozen.segmentation is not None
        ):
            segmentation_features = frozen.segmentation
            foreground, embeddings = self.segmentation_head.predict(segmentation_features)
            segmentation_sampled = sample_rectangles(
                segmentation_features,
                rects,
                SEGMENTATION_STRIDE,
                config.roi_grid,
                config.roi_context_scale,
            )  # [B,M,Cs*G]
            outputs["segmentation_tokens"] = self.segmentation_projection(segmentation_sampled)
            outputs["pred_foreground"] = foreground
            outputs["pred_instance_embedding"] = embeddings
            if self.object_tokens is not None:
                vision_tokens = vision_tokens + self.object_tokens(
                    [segmentation_features, taps[0], taps[1], proposal_features],
                    foreground,
                    embeddings,
                    rects[..., :2],
                    SEGMENTATION_STRIDE,
                )  # [B,M,d]
        outputs["vision_tokens"] = self.vision_norm(vision_tokens)  # F^vis [B,M,d]
        return outputs

    def encode_image(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        """image [B,3,Hi,Wi] (S x S in training) -> the text-free tensors `decode` needs."""
        extras = self.encode_image_with_extras(image)
        keys = ["vision_tokens", "proposal_rects", "proposal_map"]
        if "segmentation_tokens" in extras:
            keys.append("segmentation_tokens")
        return {key: extras[key] for key in keys}

    # ----------------------------------------------------------------- text side
    def decode_with_extras(
        self,
        image_features: dict[str, torch.Tensor],
        text_tokens: torch.Tensor,
        text_mask: torch.Tensor,
    ) -> dict[str, torch.Tensor]:
        text_padding = text_mask < 0.5  # [B,K] True = padding
        f_text = self.text_projection(text_tokens)  # [B,K,d]
        z_text, z_vis, z_seg = self.attention(
            f_text,
            text_padding,
            image_features["vision_tokens"],
            image_features.get("segmentation_tokens"),
        )
        scores, presence = self.scoring_head(z_text, text_padding, z_vis, z_seg)
        quality = None
        if self.grasp_quality is not None:
            tokens = image_features["vision_tokens"]
            if self.config.grasp_quality_detached:
                tokens = tokens.detach()
            quality = self.grasp_quality(tokens)  # [B,M]
            scores = scores + nn.functional.logsigmoid(quality)
        rects = image_features["proposal_rects"]
        outputs = {
            "pred_rects": rects,
            "pred_scores": scores,
            "pred_presence": presence,
            "z_vis": z_vis,
        }
        if quality is not None:
            outputs["pred_quality"] = quality
        if not self.training:  # only for visualisation; ~3% of a training step otherwise
            grid = image_features["proposal_map"].shape[-2:]
            outputs["pred_attention"] = self.attention_map(rects, scores, grid[0], grid[1])
        if z_seg is not None:
            outputs["z_seg"] = z_seg
        return outputs

    def decode(
        self,
        image_features: dict[str, torch.Tensor],
        text_tokens: torch.Tensor,
        text_mask: torch.Tensor,
    ) -> dict[str, torch.Tensor]:
        """Encoder outputs + text tokens [B,K,D], mask [B,K] -> rects, scores, presence, map.

        The attention map is computed in eval mode only (decode_with_extras), so a training-
        mode decode returns the other three."""
        outputs = self.decode_with_extras(image_features, text_tokens, text_mask)
        keys = ("pred_rects", "pred_scores", "pred_presence", "pred_attention")
        return {key: outputs[key] for key in keys if key in outputs}

    def attention_map(
        self, rects: torch.Tensor, scores: torch.Tensor, height: int, width: int
    ) -> torch.Tensor:
        """Score-weighted proposal footprint [B,Hf,Wf] in 0..1 on the Hf x Wf proposal grid
        (for visualisation)."""
        stride = self.config.feature_stride
        centres = cell_centres(height, width, stride, rects).reshape(2, height * width)  # [2,Hf*Wf]
        weights = torch.softmax(scores, dim=1)  # [B,M]
        dx = centres[0].view(1, 1, -1) - rects[..., 0:1]  # [B,M,Hf*Wf]
        dy = centres[1].view(1, 1, -1) - rects[..., 1:2]  # [B,M,Hf*Wf]
        sigma = (0.5 * rects[..., 2:3]).clamp(min=float(stride))  # [B,M,1]
        footprint = torch.exp(-(dx * dx + dy * dy) / (2.0 * sigma * sigma))  # [B,M,Hf*Wf]
        heat = (weights.unsqueeze(-1) * footprint).sum(1)  # [B,Hf*Wf]
        heat = heat / heat.max(dim=1, keepdim=True).values.clamp(min=1e-12)
        return heat.reshape(-1, height, width)  # [B,Hf,Wf]

    # ----------------------------------------------------------------- both
    def forward(
        self,
        image: torch.Tensor,
        text_tokens: torch.Tensor,
        text_mask: torch.Tensor,
        other_prompts: int = 0,
    ) -> dict[str, torch.Tensor]:
        """decode(encode_image(image)) plus the training extras (dense maps, z^vis, z^seg)."""
        frozen = self.frozen_features(image)
        return self.forward_frozen(frozen, text_tokens, text_mask, other_prompts)

    def score_other_prompts(
        self,
        image_features: dict[str, torch.Tensor],
        text_tokens: torch.Tensor,
        text_mask: torch.Tensor,
        count: int,
    ) -> dict[str, torch.Tensor]:
        """Row b's proposals scored under the prompts of rows b-1 .. b-count (rolled batch)."""
        batch = text_tokens.shape[0]
        shifts = range(1, count + 1)
        features: dict[str, torch.Tensor] = {
            key: image_features[key].repeat(count, *[1] * (image_features[key].dim() - 1))
            for key in ("vision_tokens", "segmentation_tokens", "proposal_rects", "proposal_map")
            if key in image_features
        }  # each [R*B,...]: the batch repeated once per shift
        tokens = torch.cat([text_tokens.roll(shift, 0) for shift in shifts])  # [R*B,K,D]
        mask = torch.cat([text_mask.roll(shift, 0) for shift in shifts])  # [R*B,K]
        scores = self.decode_with_extras(features, tokens, mask)["pred_scores"]  # [R*B,M]
        with torch.no_grad():
            sentence = nn.functional.normalize(pool_text(text_tokens, text_mask), dim=-1)  # [B,D]
            similarity = torch.stack(
                [(sentence * sentence.roll(shift, 0)).sum(-1) for shift in shifts], 1
            )  # [B,R]
        return {
            "pred_scores_other_prompts": scores.view(count, batch, -1).transpose(0, 1),  # [B,R,M]
            "other_prompt_similarity": similarity,
        }

    def forward_frozen(
        self,
        frozen: FrozenFeatures,
        text_tokens: torch.Tensor,
        text_mask: torch.Tensor,
        other_prompts: int = 0,
    ) -> dict[str, torch.Tensor]:
        """forward() from precomputed frozen features (the training fast path).

        `other_prompts` R > 0 also scores row b's proposals under the prompts of rows b-1 ..
        b-R (maskgrasp.losses_names): "pred_scores_other_prompts" [B,R,M] and the
        cosine of the prompts' mean token embeddings, "other_prompt_similarity" [B,R]."""
        image_features = self.encode_frozen_features(frozen)
        outputs = self.decode_with_extras(image_features, text_tokens, text_mask)
        if other_prompts > 0:
            outputs.update(
                self.score_other_prompts(image_features, text_tokens, text_mask, other_prompts)
            )
        for key in ("pred_dense", "proposal_logits", "proposal_cells"):
            outputs[key] = image_features[key]
        for key in ("pred_foreground", "pred_instance_embedding"):
            if key in image_features:
                outputs[key] = image_features[key]
        return outputs


if __name__ == "__main__":
    from maskgrasp.model.registry import count_parameters

    model = MaskGrasp(MaskGraspConfig())
    for component, counts in count_parameters(model).items():
        print(f"{component:>24}: {counts}")
