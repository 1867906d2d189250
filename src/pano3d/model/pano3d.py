"""The Pano3D model: a reconstruction backbone plus the segmentation head, for both backbone kinds.

    model = Pano3D(pano3d_preset("tiny_all_to_all"))
    out = model.forward_all(images)                       # all-to-all: every frame sees every frame

    memory, out_kf = model.update(keyframes)               # online, phase 1: fill the memory
    out = model.render(frames, memory, out_kf.segmentation.queries)   # phase 2: same query identities

Images are always (B, N, 3, H, W) floats in [0, 1], H and W multiples of the patch size.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from pano3d.backbones.all_to_all import AllToAllBackbone
from pano3d.backbones.base import GeometryOutput
from pano3d.backbones.online import OnlineBackbone
from pano3d.errors import UserError
from pano3d.heads.class_head import TextClassHead
from pano3d.heads.mask_decoder import SegmentationOutput
from pano3d.heads.segmentation_head import Pano3DHead
from pano3d.model.config import Pano3DConfig
from pano3d.model.io import build_context, load_state_into, read_pano3d_folder, save_pano3d


@dataclass
class Pano3DOutput:
    geometry: GeometryOutput
    segmentation: SegmentationOutput


def build_backbone(config: Pano3DConfig) -> nn.Module:
    """The backbone module named by `config.backbone`, sized by `config.backbone_config`."""
    backbone_config = config.typed_backbone_config()
    if config.backbone == "online":
        return OnlineBackbone(backbone_config)
    return AllToAllBackbone(backbone_config)


def _check_images(images: torch.Tensor) -> None:
    if images.ndim != 5 or images.shape[2] != 3:
        raise ValueError(f"images must be (B, N, 3, H, W), got {tuple(images.shape)}")
    if not images.is_floating_point():
        raise ValueError(f"images must be floats in [0, 1], got dtype {images.dtype}")
    if images.numel() and images.device.type != "meta" and float(images.amax()) > 1.0 + 1e-3:
        raise ValueError("images must be in [0, 1]; divide 8-bit images by 255")


def _camera_flag(compute_cameras: bool) -> dict[str, bool]:
    # passed only when asked for, so backbones without the option still work
    return {"compute_cameras": True} if compute_cameras else {}


PARAMETER_GROUPS = ("encoder", "geometry_decoder", "bridge", "segmentation", "image_features")


class Pano3D(nn.Module):
    """Backbone (`backbone.*`) + segmentation head (`head.*`).

    backbone: optional prebuilt backbone module (tests, custom backbones); by default it is built
              from `config`. It must return `GeometryOutput` with E_i / F_i of the widths given by
              `config.feature_dims()`.
    """

    def __init__(self, config: Pano3DConfig, backbone: nn.Module | None = None) -> None:
        super().__init__()
        config.validate()
        self.config = config
        # True for a model loaded from a backbone-only folder (`from_pretrained`): a fresh, untrained
        # head, so it predicts geometry only (`pano3d predict` writes no segments and refuses --classes)
        self.geometry_only = False
        self.backbone = backbone if backbone is not None else build_backbone(config)
        enc_dim, dec_dim = config.feature_dims()
        self.head = Pano3DHead(config.head, enc_dim, dec_dim)
        self.set_trainable(encoder=not config.freeze_encoder, decoder=not config.freeze_decoder)

    # ----------------------------------------------------------------- training switches
    def encoder_parameters(self) -> list[nn.Parameter]:
        """Parameters of the monocular encoder (the backbone's `encoder` sub-module)."""
        encoder = getattr(self.backbone, "encoder", None)
        return list(encoder.parameters()) if isinstance(encoder, nn.Module) else []

    def decoder_parameters(self) -> list[nn.Parameter]:
        """Backbone parameters outside the encoder: the geometry decoder and its 3D heads."""
        encoder_ids = {id(p) for p in self.encoder_parameters()}
        return [p for p in self.backbone.parameters() if id(p) not in encoder_ids]

    def parameter_groups(self) -> dict[str, list[str]]:
        """The model's named parameter groups -> parameter names (as in `named_parameters()`,
        in that order): `encoder` (the frozen monocular encoder), `geometry_decoder` (the rest
        of the backbone: geometry decoder, 3D heads, register tokens), `bridge` (the feature
        bridge and upscaler, with the optional pixel stem and dense read-outs) and `segmentation`
        (mask decoder and class head), `image_features` (the optional pretrained CNN branch of
        `HeadConfig.image_backbone`, empty without it). Every parameter is in exactly one group."""
        encoder = {id(p) for p in self.encoder_parameters()}
        owners = [
            (self.head, "bridge"),  # stem and dense read-outs; bridge and decoder are set below
            (self.head.bridge, "bridge"),
            (self.head.decoder, "segmentation"),
            *([(self.head.image_features, "image_features")] if self.head.image_features is not None else []),
            (self.backbone, "geometry_decoder"),
        ]
        group_of = {id(p): group for module, group in owners for p in module.parameters()}
        group_of.update({i: "encoder" for i in encoder})
        groups: dict[str, list[str]] = {name: [] for name in PARAMETER_GROUPS}
        for name, param in self.named_parameters():
            groups[group_of[id(param)]].append(name)
        return groups

    def set_trainable(self, encoder: bool, decoder: bool, head: bool = True) -> None:
        """Set `requires_grad` per part (the paper: encoder frozen, decoder and head trained).

        The config's freeze flags follow, so a saved model records how it was trained.
        """
        self.config.freeze_encoder, self.config.freeze_decoder = not encoder, not decoder
        for p in self.decoder_parameters():
            p.requires_grad_(decoder)
        for p in self.encoder_parameters():
            p.requires_grad_(encoder)
        for p in self.head.parameters():
            p.requires_grad_(head)
        image_tokens = getattr(self.backbone, "image_tokens", None)
        if image_tokens is not None:
            image_tokens.net.requires_grad_(False)  # the hybrid tokens' CNN stays frozen

    # ----------------------------------------------------------------- forward passes
    def segment(
        self,
        geometry: GeometryOutput,
        queries: torch.Tensor | None = None,
        keep_aux: bool | None = None,
        images: torch.Tensor | None = None,
    ) -> SegmentationOutput:
        """Run the head on a backbone output, starting from `queries` (B, K, D) or the learned ones.

        keep_aux: keep the deep-supervision predictions (default: in training mode only).
        images: the frames (B, N, 3, H, W) of `geometry`; needed by a head with a pixel stem.
        """
        return self.head(geometry.enc_features, geometry.dec_features, queries, keep_aux, images)

    def forward_all(self, images: torch.Tensor) -> Pano3DOutput:
        """All-to-all backbone: images (B, N, 3, H, W) -> Pano3DOutput for all N frames jointly."""
        if self.config.backbone != "all_to_all":
            raise ValueError(
                "forward_all needs the all-to-all backbone; use update / render for the online one"
            )
        _check_images(images)
        geometry = self.backbone(images)
        return Pano3DOutput(geometry, self.segment(geometry, images=images))

    def update(
        self,
        images: torch.Tensor,
        memory: Any = None,
        queries: torch.Tensor | None = None,
        detach_queries: bool = True,
        compute_cameras: bool = False,
    ) -> tuple[Any, Pano3DOutput]:
        """Online phase 1: add keyframes (B, N, 3, H, W) to the geometric memory and refine the
        object queries on their features.

        queries: carried query state (B, K, D) from an earlier call, or None for the learned queries.
        detach_queries: stop the gradient through the carried state (what training uses).
        compute_cameras: ask the backbone for camera poses (`geometry.camera_poses`).
        Returns (new memory, output); `output.segmentation.queries` is the state to carry on.
        """
        self._check_online()
        _check_images(images)
        encoded = self.backbone.encode(images)
        memory, geometry = self.backbone.update(encoded, memory, **_camera_flag(compute_cameras))
        segmentation = self.segment(geometry, self._carried(queries, detach_queries), images=images)
        return memory, Pano3DOutput(geometry, segmentation)

    def render(
        self,
        images: torch.Tensor,
        memory: Any,
        queries: torch.Tensor,
        detach_queries: bool = True,
        compute_cameras: bool = False,
    ) -> Pano3DOutput:
        """Online phase 2: frames (B, N, 3, H, W) attend to the frozen memory; the mask decoder starts
        from the carried query state (B, K, D), so query k keeps its instance identity."""
        self._check_online()
        _check_images(images)
        if queries is None:
            raise ValueError("render needs the query state from update(...).segmentation.queries")
        geometry = self.backbone.render(self.backbone.encode(images), memory, **_camera_flag(compute_cameras))
        segmentation = self.segment(geometry, self._carried(queries, detach_queries), images=images)
        return Pano3DOutput(geometry, segmentation)

    def forward(self, images: torch.Tensor) -> Pano3DOutput:
        """All-to-all: `forward_all`. Online: one update pass over all frames from an empty memory."""
        if self.config.backbone == "all_to_all":
            return self.forward_all(images)
        return self.update(images)[1]

    def _check_online(self) -> None:
        if self.config.backbone != "online":
            raise ValueError("update / render need the online backbone; use forward_all for all-to-all")

    @staticmethod
    def _carried(queries: torch.Tensor | None, detach: bool) -> torch.Tensor | None:
        return queries.detach() if (queries is not None and detach) else queries

    # ----------------------------------------------------------------- sizes
    @property
    def patch_size(self) -> int:
        """Pixels per patch side of the backbone (images must be multiples of it)."""
        return int(self.config.typed_backbone_config().patch_size)

    @property
    def default_resolution(self) -> int:
        """Long image side the backbone was sized for: MUSt3R `img_size`, Pi3 its 37-patch grid (518)."""
        backbone = self.config.typed_backbone_config()
        if self.config.backbone == "online":
            return int(backbone.img_size)
        return int(backbone.patch_size * backbone.pos_embed_grid)

    # ----------------------------------------------------------------- classes
    @property
    def class_names(self) -> list[str]:
        names = self.config.head.class_names
        return list(names) if names else [f"class_{i}" for i in range(self.config.head.num_classes)]

    @property
    def thing_classes(self) -> list[bool]:
        """Per class: True = thing (instances), False = stuff. All things unless the config says."""
        flags = self.config.head.thing_classes
        return [bool(f) for f in flags] if flags else [True] * self.config.head.num_classes

    @property
    def logit_scale(self) -> float | None:
        """The multiplier of the text-similarity logits (exp of the learned log scale); None if dense."""
        class_head = self.head.decoder.class_head
        return float(class_head.logit_scale.detach().exp()) if isinstance(class_head, TextClassHead) else None

    def set_class_embeddings(
        self,
        embeddings: torch.Tensor | np.ndarray,
        names: Sequence[str],
        text_encoder: str | None = None,
        thing_classes: Sequence[bool] | None = None,
        text_template: str | None = None,
    ) -> None:
        """Swap the text-embedding matrix C (C', D_text) and its class names (open vocabulary).

        thing_classes: one flag per name (default: all things). The config follows (num_classes,
        class_names, thing_classes, text_encoder, text_template), so `save_pretrained` keeps them.
        """
        class_head = self.head.decoder.class_head
        if not isinstance(class_head, TextClassHead):
            raise UserError(
                "this model has a dense class head; its classes cannot be swapped for text embeddings"
            )
        embeddings = torch.as_tensor(
            np.asarray(embeddings) if not torch.is_tensor(embeddings) else embeddings
        )
        names = [str(n) for n in names]
        if embeddings.ndim != 2 or embeddings.shape[0] != len(names):
            raise UserError(
                f"class embeddings {tuple(embeddings.shape)} must be (num_names={len(names)}, "
                f"{self.config.head.text_dim})"
            )
        if embeddings.shape[1] != self.config.head.text_dim:
            raise UserError(
                f"class embeddings have width {embeddings.shape[1]} but the model's text space is "
                f"{self.config.head.text_dim}-d (encoder {self.config.head.text_encoder or 'unknown'}); "
                "embed the names with the model's text encoder"
            )
        flags = [bool(f) for f in thing_classes] if thing_classes is not None else []
        if flags and len(flags) != len(names):
            raise UserError(f"{len(flags)} thing_classes flags given for {len(names)} class names")
        class_head.set_class_embeddings(embeddings.float())
        self.config.head.num_classes = len(names)
        self.config.head.class_names = names
        self.config.head.thing_classes = flags
        if text_encoder is not None:
            self.config.head.text_encoder = text_encoder
        if text_template is not None:
            self.config.head.text_template = text_template

    # ----------------------------------------------------------------- folders
    @classmethod
    def from_pretrained(
        cls, path_or_name: str | Path, device: str | torch.device = "cpu", head: Any = None
    ) -> Pano3D:
        """Load a Pano3D folder, a backbone-only folder (fresh head from `head`, a `HeadConfig`, or
        defaults) or a shipped model name (`pano3d.model.io.read_pano3d_folder`)."""
        path, config, state, backbone_only = read_pano3d_folder(path_or_name, head)
        with build_context(state):  # no random init of weights that are overwritten (large models)
            backbone = build_backbone(config) if backbone_only else None
            model = None if backbone_only else cls(config)
        if backbone_only:
            load_state_into(backbone, state, path)
            model = cls(config, backbone=backbone)
            model.geometry_only = True  # its head is untrained: callers predict geometry only
            return model.to(device)
        load_state_into(model, state, path)
        return model.to(device)

    def save_pretrained(
        self, path: str | Path, dtype: torch.dtype | None = None, provenance: dict | None = None
    ) -> Path:
        """Write `path/config.json` + `path/model.safetensors` atomically; `dtype` (e.g.
        torch.bfloat16) stores the weights smaller, `provenance` records how they were made."""
        return save_pano3d(self, path, dtype=dtype, provenance=provenance)


def load_pano3d(
    path_or_name: str | Path, device: str | torch.device = "cpu", head: Any = None
) -> Pano3D:
    """`Pano3D.from_pretrained(path_or_name, device, head)`: raises `UserError` for unknown names,
    malformed folders, corrupt weights, or missing / unexpected / mis-shaped keys."""
    return Pano3D.from_pretrained(path_or_name, device=device, head=head)
