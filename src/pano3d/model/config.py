"""`Pano3DConfig`: which backbone, its sizes, the head sizes and what is frozen; named presets.

    cfg = pano3d_preset("tiny")                       # tests
    cfg = pano3d_preset("paper_pi3")                  # the paper's all-to-all model
    cfg = apply_overrides(cfg, ["head.num_queries=200"])

The backbone sizes are kept as a plain mapping (`backbone_config`) and turned into the typed
`OnlineBackboneConfig` / `AllToAllBackboneConfig` by `typed_backbone_config()`, so errors name the
key (`backbone_config.dec_depth`) and a config file needs no type tag.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

from pano3d.backbones.all_to_all.config import AllToAllBackboneConfig, all_to_all_preset
from pano3d.backbones.online.config import OnlineBackboneConfig, online_preset
from pano3d.config import from_dict, to_dict
from pano3d.errors import UserError
from pano3d.heads.config import HeadConfig

BackboneKind = Literal["online", "all_to_all"]

# architecture names used by backbone-only model folders (pano3d.backbones.io)
ARCHITECTURE_OF_BACKBONE = {"online": "must3r", "all_to_all": "pi3"}
BACKBONE_OF_ARCHITECTURE = {v: k for k, v in ARCHITECTURE_OF_BACKBONE.items()}


CAMERA_SOURCES = ("pointmaps", "matches")


@dataclass
class Pano3DConfig:
    """The whole model.

    backbone:        "online" (MUSt3R architecture, memory) or "all_to_all" (Pi3 architecture).
    backbone_config: the backbone's config as a mapping (missing keys take that config's defaults).
    head:            sizes of the bridge, upscaler, mask decoder and class head.
    freeze_encoder:  keep the monocular encoder frozen (the paper does).
    freeze_decoder:  also freeze the geometry decoder and 3D heads (ablation; paper fine-tunes it).
    min_confidence:  the confidence threshold of exported point clouds recommended for these
                     weights (confidence scales differ between models); None = the library default.
    cameras:         where predictions take their cameras from, recommended for these weights:
                     "pointmaps" (the paper: each view's global pointmap fitted to its local one)
                     or "matches" (solved from image matches on the per-view depth,
                     `pano3d.inference.match_cameras`; for weights whose global head does not
                     register views). `PredictOptions.cameras` overrides it.
    """

    backbone: BackboneKind = "online"
    backbone_config: dict[str, Any] = field(default_factory=dict)
    head: HeadConfig = field(default_factory=HeadConfig)
    freeze_encoder: bool = True
    freeze_decoder: bool = False
    min_confidence: float | None = None
    cameras: str = "pointmaps"

    def typed_backbone_config(self):
        """-> OnlineBackboneConfig | AllToAllBackboneConfig built (and validated) from `backbone_config`."""
        config_class = OnlineBackboneConfig if self.backbone == "online" else AllToAllBackboneConfig
        return from_dict(config_class, dict(self.backbone_config), prefix="backbone_config")

    def feature_dims(self) -> tuple[int, int]:
        """(D_enc, D_dec): widths of E_i and F_i. Pi3's F_i concatenates its last two layers."""
        cfg = self.typed_backbone_config()
        if self.backbone == "online":
            return cfg.enc_embed_dim, cfg.dec_embed_dim
        return cfg.enc_embed_dim, 2 * cfg.dec_embed_dim

    def validate(self) -> None:
        if self.backbone not in ARCHITECTURE_OF_BACKBONE:
            raise UserError(f"config key 'backbone': {self.backbone!r}; allowed: online, all_to_all")
        self.typed_backbone_config()
        self.head.validate()
        if self.cameras not in CAMERA_SOURCES:
            raise UserError(f"config key 'cameras': {self.cameras!r}; allowed: {', '.join(CAMERA_SOURCES)}")


def _backbone_dict(kind: str, preset: str) -> dict[str, Any]:
    if kind == "online":
        return to_dict(online_preset(preset))
    return to_dict(all_to_all_preset(preset))


TINY_HEAD = HeadConfig(
    bridge_hidden_dim=64, hidden_dim=32, mask_dim=32, num_heads=2, ffn_dim=64, num_layers=2,
    num_queries=8, num_classes=5, text_dim=32, text_encoder="hash:32",
)  # fmt: skip
SMALL_HEAD = HeadConfig(
    bridge_hidden_dim=256, hidden_dim=128, mask_dim=64, num_heads=4, ffn_dim=512, num_layers=6,
    num_queries=50, num_classes=20, text_dim=384, text_encoder="minilm",
)  # fmt: skip
# the paper: 9-layer 256-d Mask2Former decoder, CLIP ViT-B text space (512-d); 100 queries for
# ScanNet / ScanNet200 (MUSt3R model here), 200 for ScanNet++ (Pi3 model here)
PAPER_MUST3R_HEAD = HeadConfig(num_queries=100, num_classes=20, text_dim=512)
PAPER_PI3_HEAD = HeadConfig(num_queries=200, num_classes=100, text_dim=512)

# preset name -> (backbone kind, backbone preset, head)
_PRESETS: dict[str, tuple[str, str, HeadConfig]] = {
    "tiny": ("online", "tiny", TINY_HEAD),
    "tiny_all_to_all": ("all_to_all", "tiny", TINY_HEAD),
    "small": ("online", "small", SMALL_HEAD),
    "small_all_to_all": ("all_to_all", "small", SMALL_HEAD),
    "paper_must3r": ("online", "official_512", PAPER_MUST3R_HEAD),
    "paper_pi3": ("all_to_all", "official", PAPER_PI3_HEAD),
}
PRESET_NAMES = tuple(_PRESETS)


def pano3d_preset(name: str) -> Pano3DConfig:
    """A fresh copy of the named preset: tiny, tiny_all_to_all, small, small_all_to_all,
    paper_must3r, paper_pi3."""
    if name not in _PRESETS:
        raise UserError(f"unknown Pano3D preset {name!r}; allowed presets: {', '.join(PRESET_NAMES)}")
    kind, backbone_preset, head = _PRESETS[name]
    head = dataclasses.replace(head, class_names=list(head.class_names))
    return Pano3DConfig(backbone=kind, backbone_config=_backbone_dict(kind, backbone_preset), head=head)
