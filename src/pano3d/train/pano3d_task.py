"""The Pano3D training task: model + losses + sequences of labelled frames (paper Sec. 3.3-3.4, A).

Stages (`stage`):
- `dense`: one update pass over short sequences, geometry loss plus the dense auxiliary losses on
  the mask features (needs `head.dense_aux`; the mask decoder is not run): pretraining of the
  encoder, decoder, bridge and stem of a model that has no pretrained backbone (not in the paper);
- `geometry`: geometry loss only, segmentation head frozen and not run (our stand-in for the
  pretrained reconstruction model the paper starts from);
- `joint`: L_total = lambda_geo * L_geo + L_sem (the paper's Pano3D, "G + S");
- `semantic`: segmentation loss only with the geometry decoder trainable ("FT Semantics Only");
  combine with `model.freeze_decoder` for "Frozen Geo + Sem Head".

Online backbone, two-phase memory training (Fig. A1): k update views are sampled, the update pass
fills the memory and refines the queries, the render pass runs on all N views from the carried
query state (stop-gradient); both phases' masks are matched once against the scene-level targets,
and the geometry loss runs on both phases' pointmaps.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

import torch
from torch import nn
from torch.utils.data import Dataset

from pano3d.backbones.online.pointmap_head import LinearPointmapHead
from pano3d.classes import load_class_set
from pano3d.config import from_dict, to_dict
from pano3d.data.dataset import SequenceDataset, collate
from pano3d.data.reader import list_scene_folders
from pano3d.data.real import RealDataConfig, build_real_dataset
from pano3d.data.sampler import SequenceSamplerConfig
from pano3d.data.synth.classes import CLASS_NAMES, THING_CLASSES
from pano3d.data.synth.pool import PoolDataset, SynthPoolConfig
from pano3d.data.synth.writer import generate_dataset
from pano3d.data.transforms import TransformConfig
from pano3d.errors import UserError
from pano3d.losses import (
    LossConfig,
    SetCriterion,
    all_to_all_geometry_loss_from_batch,
    build_batch_targets,
    combine_phase_geometry,
    combine_phase_predictions,
    dense_aux_losses,
    online_geometry_loss,
    online_geometry_loss_from_batch,
    plan_two_phase,
    total_loss,
    two_phase_geometry_batch,
    two_phase_targets,
)
from pano3d.losses.dense_aux import DenseAuxLossConfig
from pano3d.model import Pano3D
from pano3d.model.config import Pano3DConfig, pano3d_preset
from pano3d.model.io import resolve_model_path
from pano3d.text.cache import embed_texts
from pano3d.train.logging import console
from pano3d.train.optim import ParamGroupSpec
from pano3d.train.task import EvalResult, EvalShard, Split, StepOutput

logger = logging.getLogger(__name__)
Stage = Literal["dense", "geometry", "joint", "semantic"]
# model parameter groups with their own optimiser settings (config keys optim.groups.<name>)
TRAINED_GROUPS = ("encoder", "bridge", "segmentation", "geometry_decoder", "image_features")
# dataset -> the class set its reader maps labels to
_REAL_CLASS_SETS = {
    "scannet": lambda cfg: cfg.scannet.classes,
    "scannet200": lambda cfg: "scannet200",
    "scannetpp": lambda cfg: "scannetpp100",
    "hypersim": lambda cfg: "nyu40",
}


@dataclass
class SynthDataConfig:
    """Procedural scenes for training / validation, generated once into `root` when missing."""

    root: str = "data/synth_train"
    scenes: int = 64
    frames: int = 24
    size: tuple[int, int] = (224, 224)  # (width, height) rendered
    seed: int = 0
    workers: int = 2


@dataclass
class Pano3DTaskConfig:
    """model: a Pano3D preset name; model_overrides: keys of Pano3DConfig replaced on top of it.
    init_from: a model folder (Pano3D or backbone-only) whose weights start the run.
    init_other_backbone: let `init_from` hold a backbone of another kind (online / all_to_all) than
        the `model` preset's; without it such a folder is refused. Its sizes are always the folder's.
    init_head: when the folder's head config differs from the requested one, "fresh" initialises the
        requested head anew (the E / F / gamma ablations), "matching" keeps every head tensor whose
        name and shape match (e.g. to add an image branch to a trained head).
    A head with `image_backbone` starts that CNN from its ImageNet weights unless init_from has it.
    reset_confidence: at step 0, zero the pointmap head's confidence channel (C = 2 everywhere), so
        that a confidence stuck at its floor in init_from can learn again (`LinearPointmapHead`).
    text_encoder / text_template: the text space of the class matrix C (see pano3d.text).
    real_data / real_val_data: train / validate on a real dataset instead of train_data / val_data;
        `transform` applies to real data too (`train_transform`, `val_transform`).
    """

    stage: Stage = "joint"
    model: str = "tiny"
    model_overrides: dict[str, Any] = field(default_factory=dict)
    init_from: str = ""
    init_other_backbone: bool = False
    init_head: Literal["fresh", "matching"] = "fresh"
    reset_confidence: bool = False
    text_encoder: str = "minilm"
    text_template: str = "{}"
    losses: LossConfig = field(default_factory=LossConfig)
    train_data: SynthDataConfig = field(default_factory=SynthDataConfig)
    val_data: SynthDataConfig = field(
        default_factory=lambda: SynthDataConfig(root="data/synth_val", scenes=4, seed=1_000_003)
    )
    real_data: RealDataConfig | None = None  # train on ScanNet / ScanNet200 / ScanNet++ / HyperSim instead
    real_val_data: RealDataConfig | None = None
    pool: SynthPoolConfig | None = None  # train on a rolling procedural pool instead of train_data
    # stage "dense" without the geometry decoder: F_i = 0, no geometry loss (encoder pretraining)
    dense_encoder_only: bool = False
    sampler: SequenceSamplerConfig = field(default_factory=SequenceSamplerConfig)
    transform: TransformConfig = field(default_factory=TransformConfig)
    sequences_per_scene: int = 4
    data_seed_offset: int = 0
    # overrides of model_overrides.* are checked against the model config
    OVERRIDE_TYPES: ClassVar[dict] = {"model_overrides": lambda data: Pano3DConfig}

    def validate(self) -> None:
        if self.init_from and not Path(self.init_from).exists():
            resolve_model_path(self.init_from)


def _merge(base: dict, overrides: dict) -> dict:
    out = dict(base)
    for key, value in overrides.items():
        out[key] = (
            _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
        )
    return out


class TwoPhaseModel(nn.Module):
    """Wraps `Pano3D` so that one `forward` runs a whole training step's passes (DDP needs that)."""

    def __init__(self, model: Pano3D, stage: Stage, encoder_only: bool = False) -> None:
        super().__init__()
        self.model = model
        self.stage = stage
        self.encoder_only = encoder_only

    def forward(self, images: torch.Tensor, update_views: torch.Tensor | None = None):
        """images (B, N, 3, H, W) in [0, 1] -> (update output, render output) or (output, None)."""
        model = self.model
        if self.stage == "dense":
            return self._dense_forward(images)
        if model.config.backbone == "all_to_all":
            if self.stage == "geometry":
                return model.backbone(images), None
            return model.forward_all(images), None
        update_images = images[:, update_views]
        if self.stage == "geometry":
            backbone = model.backbone
            memory, update_geo = backbone.update(backbone.encode(update_images))
            return update_geo, backbone.render(backbone.encode(images), memory)
        memory, update = model.update(update_images)
        render = model.render(images, memory, update.segmentation.queries, detach_queries=True)
        return update, render


    def _dense_forward(self, images: torch.Tensor):
        """-> (GeometryOutput of all frames or None, the head's dense read-outs). With
        `encoder_only` the decoder is not run and F_i is zero (only E_i feeds the bridge)."""
        model = self.model
        if self.encoder_only:
            enc = model.backbone.encode(images)
            B, N = images.shape[:2]
            h, w = enc.grid
            enc_features = enc.tokens.reshape(B, N, h, w, -1)
            dec_dim = model.config.feature_dims()[1]
            dec_features = enc_features.new_zeros(B, N, h, w, dec_dim)
            _, mask_features = model.head.features(enc_features, dec_features, images)
            return None, model.head.dense_outputs(mask_features)
        if model.config.backbone == "online":
            geometry = model.backbone.update(model.backbone.encode(images))[1]
        else:
            geometry = model.backbone(images)
        _, mask_features = model.head.features(geometry.enc_features, geometry.dec_features, images)
        return geometry, model.head.dense_outputs(mask_features)


def _layers(segmentation) -> list[tuple[torch.Tensor, torch.Tensor]]:
    return list(segmentation.aux) + [(segmentation.class_logits, segmentation.mask_logits)]


class Pano3DTask:
    config_class = Pano3DTaskConfig

    def __init__(self, config: Pano3DTaskConfig) -> None:
        self.config = config
        self._criterion: SetCriterion | None = None
        self._class_names: list[str] | None = None
        self._thing: list[bool] | None = None
        self._evaluating = False  # evaluation steps make no collective (losses stay rank-local)
        self._image_tokens_loaded = False  # set by _initial_model: the init_from folder had them

    # ------------------------------------------------------------------ model
    def model_config(self) -> Pano3DConfig:
        base = to_dict(pano3d_preset(self.config.model))
        return from_dict(Pano3DConfig, _merge(base, self.config.model_overrides))

    def build_model(self) -> nn.Module:
        cfg = self.model_config()
        names, things = self._classes()
        cfg.head.num_classes = len(names)
        cfg.head.class_names = list(names)
        cfg.head.thing_classes = list(things)
        cfg.head.text_encoder = self.config.text_encoder
        cfg.head.text_template = self.config.text_template
        if cfg.head.class_head == "text":
            cfg.head.text_dim = int(embed_texts(names[:1], self.config.text_encoder).shape[1])
        model, head_loaded = self._initial_model(cfg) if self.config.init_from else (Pano3D(cfg), set())
        size, patch = self.train_transform().size, model.patch_size
        if size is not None and (size[0] % patch or size[1] % patch):
            raise UserError(
                f"task.options.transform.size {list(size)}: width and height must be multiples of the "
                f"backbone's patch size {patch} (e.g. {[max(patch, v // patch * patch) for v in size]})"
            )
        if self.config.reset_confidence:
            for module in model.modules():
                if isinstance(module, LinearPointmapHead):
                    module.reset_confidence()
        image_tokens = getattr(model.backbone, "image_tokens", None)
        if image_tokens is not None and not self._image_tokens_loaded:
            image_tokens.load_imagenet()
        branch_loaded = any(k.startswith("image_features.") for k in head_loaded)
        if model.head.image_features is not None and not branch_loaded:
            model.head.image_features.load_imagenet()
        if cfg.head.class_head == "text":
            embeddings = embed_texts(names, self.config.text_encoder, self.config.text_template)
            model.set_class_embeddings(
                embeddings, names, thing_classes=things, text_encoder=self.config.text_encoder
            )
        model.set_trainable(
            encoder=not cfg.freeze_encoder,
            decoder=not cfg.freeze_decoder,
            head=self.config.stage != "geometry",
        )
        if self.config.stage == "dense":
            if model.head.dense_aux is None:
                raise UserError("task stage 'dense' needs model_overrides.head.dense_aux: true")
            model.head.decoder.requires_grad_(False)  # not run in this stage
        if model.head.dense_aux is not None:
            _freeze_unweighted_read_outs(model.head.dense_aux, self.config.losses.dense_aux)
        return TwoPhaseModel(model, self.config.stage, self.config.dense_encoder_only)

    def _initial_model(self, cfg: Pano3DConfig) -> tuple[Pano3D, set[str]]:
        """The model that `init_from` starts and the names of the head tensors it took from there:
        its backbone (sizes and weights) always; its head weights when the folder's head config
        equals the requested one, else per `init_head` (none, or those that match)."""
        source = Pano3D.from_pretrained(self.config.init_from, head=cfg.head)
        self._check_init_backbone(source.config, cfg)
        self._image_tokens_loaded = bool(source.config.backbone_config.get("image_tokens"))
        wanted = dataclasses.replace(
            source.config,
            backbone_config=_with_added_modules(source.config.backbone_config, cfg.backbone_config),
            head=cfg.head,
            freeze_encoder=cfg.freeze_encoder,
            freeze_decoder=cfg.freeze_decoder,
        )
        if source.config.head == cfg.head and source.config.backbone_config == wanted.backbone_config:
            source.config = wanted
            return source, set(source.head.state_dict())
        model = Pano3D(wanted)
        _load_backbone_adding(model.backbone, source.backbone.state_dict())
        if source.config.head == cfg.head:  # only the backbone gained modules: the head is the folder's
            model.head.load_state_dict(source.head.state_dict())
            return model, set(source.head.state_dict())
        kept: set[str] = set()
        if self.config.init_head == "matching":
            target, available = model.head.state_dict(), source.head.state_dict()
            kept = {k for k, v in available.items() if k in target and target[k].shape == v.shape}
            model.head.load_state_dict({k: available[k] for k in kept}, strict=False)
        logger.warning(
            "init_from %s: its head config differs from the requested one; backbone weights loaded, "
            "%d of %d head tensors kept (init_head=%s), the rest freshly initialised",
            self.config.init_from, len(kept), len(model.head.state_dict()), self.config.init_head,
        )  # fmt: skip
        return model, kept

    def _check_init_backbone(self, folder: Pano3DConfig, preset: Pano3DConfig) -> None:
        """Refuse a folder whose backbone kind differs from the preset's (unless
        `init_other_backbone`); say on the console which backbone sizes the run takes."""
        source = self.config.init_from
        if folder.backbone != preset.backbone and not self.config.init_other_backbone:
            raise UserError(
                f"task.options.init_from {source} holds a{_KIND_NAMES[folder.backbone]} backbone, but "
                f"model {self.config.model!r} is a{_KIND_NAMES[preset.backbone]} model; give a folder of "
                "that kind, another model preset, or set task.options.init_other_backbone=true"
            )
        console(
            f"init_from {source}: {folder.backbone} backbone with the folder's sizes "
            f"({backbone_sizes(folder)}); the preset {self.config.model!r} has {backbone_sizes(preset)}"
        )

    def _classes(self) -> tuple[list[str], list[bool]]:
        """The class list of the training data: the procedural classes, or the real dataset's set."""
        if self._class_names is None:
            if self.config.real_data is not None:
                class_set = load_class_set(
                    _REAL_CLASS_SETS[self.config.real_data.dataset](self.config.real_data)
                )
                self._class_names, self._thing = list(class_set.names), list(class_set.thing_mask)
            else:
                self._class_names, self._thing = list(CLASS_NAMES), list(THING_CLASSES)
        return self._class_names, self._thing

    def parameter_groups(self, model: nn.Module) -> list[ParamGroupSpec]:
        """The model's own groups (`Pano3D.parameter_groups`) with their own LRs (`optim.groups`);
        the encoder trains only when it is not frozen (the paper freezes it)."""
        groups = model.model.parameter_groups()
        return [ParamGroupSpec(name, [f"model.{n}" for n in groups[name]]) for name in TRAINED_GROUPS]

    # ------------------------------------------------------------------ data
    def _ensure_scenes(self, data: SynthDataConfig) -> Path:
        root = Path(data.root)
        existing = list_scene_folders(root) if root.is_dir() else []
        if len(existing) < data.scenes:
            generate_dataset(
                root,
                scenes=data.scenes,
                frames=data.frames,
                size=data.size,
                seed=data.seed,
                workers=data.workers,
            )
        return root

    def train_transform(self) -> TransformConfig:
        """The augmentation of the training samples: `real_data.transform` when given, else
        `transform` (for real data too: size, crop and jitter apply whichever data is read)."""
        real = self.config.real_data
        return real.transform if real is not None and real.transform is not None else self.config.transform

    def val_transform(self) -> TransformConfig:
        """Validation: `real_val_data.transform` when given, else the training size with a centre
        crop and no random augmentation (deterministic, at the trained resolution)."""
        real = self.config.real_val_data
        if real is not None and real.transform is not None:
            return real.transform
        fixed = {"crop": "center", "jitter": None, "zoom": (1.0, 1.0), "hflip": 0.0}
        return dataclasses.replace(self.train_transform(), **fixed)

    def build_dataset(self, split: Split) -> Dataset:
        real = self.config.real_data if split == "train" else self.config.real_val_data
        if real is not None:
            transform = self.train_transform() if split == "train" else self.val_transform()
            return build_real_dataset(dataclasses.replace(real, transform=transform))
        if split == "val" and self.config.real_data is not None:
            raise UserError("task.options.real_val_data is needed to evaluate a run on real data")
        if split == "train" and self.config.pool is not None:
            return PoolDataset(self.config.pool, self.config.sampler, self.config.transform)
        data = self.config.train_data if split == "train" else self.config.val_data
        root = self._ensure_scenes(data)
        return SequenceDataset.from_folder(
            root,
            sampler=self.config.sampler,
            transform=self.config.transform if split == "train" else self.val_transform(),
            sequences_per_scene=self.config.sequences_per_scene if split == "train" else 1,
        )

    def collate(self, samples: list[dict]) -> dict:
        return collate(samples)

    # ------------------------------------------------------------------ loss
    def criterion(self, num_classes: int) -> SetCriterion:
        if self._criterion is None:
            self._criterion = SetCriterion(num_classes, self.config.losses.set_criterion)
        return self._criterion

    def training_step(self, model: nn.Module, batch: dict, step: int) -> StepOutput:
        inner = model.module.model if hasattr(model, "module") else model.model
        generator = torch.Generator().manual_seed(1_000_003 * (step + 1) + self.config.data_seed_offset)
        losses_cfg = self.config.losses
        stage = self.config.stage
        metrics: dict[str, float] = {}
        named: dict[str, torch.Tensor] = {}
        if stage == "dense":
            geometry, dense = model(batch["images"])
            if geometry is not None and losses_cfg.lambda_geo:
                if inner.config.backbone == "online":
                    geo = online_geometry_loss_from_batch(geometry, batch, losses_cfg.online)
                else:
                    geo = all_to_all_geometry_loss_from_batch(geometry, batch, losses_cfg.all_to_all)
                named["geometry"] = losses_cfg.lambda_geo * geo["loss_geo"]
            named.update(dense_aux_losses(dense, batch, losses_cfg.dense_aux))
            return StepOutput(sum(named.values()), _loss_metrics(named), named)
        if inner.config.backbone == "online":
            plan = plan_two_phase(batch, losses_cfg.two_phase, generator)
            update, render = model(batch["images"], plan.update_views)
            geo_batch = two_phase_geometry_batch(batch, plan)
            update_geo = update if stage == "geometry" else update.geometry
            render_geo = render if stage == "geometry" else render.geometry
            geometry = combine_phase_geometry(update_geo, render_geo)
            if stage != "semantic":
                geo = online_geometry_loss(
                    geometry.points,
                    geometry.local_points,
                    geometry.conf,
                    geo_batch["depth"],
                    geo_batch["intrinsics"],
                    geo_batch["camera_poses"],
                    view_valid=plan.view_valid,
                    config=losses_cfg.online,
                )
                named["geometry"] = losses_cfg.lambda_geo * geo["loss_geo"]
            if stage != "geometry":
                layers = combine_phase_predictions(_layers(update.segmentation), _layers(render.segmentation))
                targets = two_phase_targets(batch, plan)
                sem = self.criterion(inner.config.head.num_classes)(
                    layers, targets, generator, across_ranks=not self._evaluating
                )
                named["semantic"] = sem.total
                self._add_dense_losses(named, render.segmentation, batch)
            metrics["render_views_masked"] = float((~plan.view_valid).float().mean())
        else:
            output, _ = model(batch["images"])
            geometry = output if stage == "geometry" else output.geometry
            if stage != "semantic":
                geo = all_to_all_geometry_loss_from_batch(geometry, batch, losses_cfg.all_to_all)
                named["geometry"] = losses_cfg.lambda_geo * geo["loss_geo"]
            if stage != "geometry":
                sem = self.criterion(inner.config.head.num_classes)(
                    _layers(output.segmentation), build_batch_targets(batch), generator,
                    across_ranks=not self._evaluating,
                )
                named["semantic"] = sem.total
                self._add_dense_losses(named, output.segmentation, batch)
        if "geometry" in named and "semantic" in named:
            loss = total_loss(
                named["geometry"] / losses_cfg.lambda_geo, named["semantic"], losses_cfg.lambda_geo
            )
            loss = loss + sum(v for k, v in named.items() if k.startswith("dense_"))
        else:
            loss = sum(named.values())
        return StepOutput(loss, {**metrics, **_loss_metrics(named)}, named)

    def _add_dense_losses(self, named: dict[str, torch.Tensor], segmentation, batch: dict) -> None:
        """Dense auxiliary losses of a head with `dense_aux` (all frames of `batch`)."""
        if segmentation.dense_class_logits is None:
            return
        outputs = (
            segmentation.dense_class_logits, segmentation.dense_embeddings, segmentation.dense_log_depth
        )
        named.update(dense_aux_losses(outputs, batch, self.config.losses.dense_aux))

    # ------------------------------------------------------------------ eval / export
    def evaluate(self, model: nn.Module, device: torch.device, shard: EvalShard) -> EvalResult:
        """Validation losses (same step function, no gradient, no collective) of this rank's
        validation sequences; the trainer averages them over all sequences."""
        dataset = self.build_dataset("val")
        result = EvalResult()
        self._evaluating = True
        try:
            with torch.no_grad():
                for index, weight in shard.items(len(dataset)):
                    batch = _to_device(self.collate([dataset[index]]), device)
                    out = self.training_step(model, batch, step=10_000_000 + index)
                    losses = {f"val_{k}": v for k, v in out.metrics.items() if k.startswith("loss_")}
                    result.add(losses, weight)
        finally:
            self._evaluating = False
        return result

    def export(
        self, model: nn.Module, path: Path, dtype: torch.dtype | None = None, provenance: dict | None = None
    ) -> Path:
        """Write the trained Pano3D as a model folder (weights stored in `dtype`, e.g. bfloat16 for
        the phase checkpoints kept in git). An online model records its training resolution as
        `img_size` (the size of `train_transform`), the resolution `pano3d predict` then resizes to."""
        inner = model.module.model if hasattr(model, "module") else model.model
        size = self.train_transform().size
        if inner.config.backbone == "online" and size and max(size) % inner.patch_size == 0:
            inner.config.backbone_config = {**inner.config.backbone_config, "img_size": int(max(size))}
        folder = Path(path)
        if folder.suffix == ".safetensors":
            folder = folder.with_suffix("")
        return inner.save_pretrained(folder, dtype=dtype, provenance=provenance)


def _freeze_unweighted_read_outs(head: nn.Module, weights: DenseAuxLossConfig) -> None:
    """A dense read-out whose loss weight is 0 gets no gradient: freeze it. DDP needs this (it waits
    for a gradient of every trainable parameter; `find_unused_parameters` cannot help, the read-out's
    output is in the graph, only the loss leaves it out), and the optimiser keeps no state for it."""
    read_outs = (
        (weights.class_weight, (head.text_projection, head.logit_scale)),
        (weights.embed_weight, (head.instance_projection,)),
        (weights.depth_weight, (head.depth_projection,)),
    )
    for weight, parts in read_outs:
        if not weight:
            for part in parts:
                part.requires_grad_(False)


# backbone config keys that add modules to a backbone: a run may switch them on over an
# `init_from` folder that lacks them (its other backbone sizes are the folder's)
_ADDED_MODULE_KEYS = {"image_tokens": "image_tokens.", "correspondence_bias": "decoder.correspondence_bias"}


def _with_added_modules(folder: dict[str, Any], requested: dict[str, Any]) -> dict[str, Any]:
    """The folder's backbone config, with the module-adding keys the run switches on."""
    added = {k: requested[k] for k in _ADDED_MODULE_KEYS if requested.get(k) and not folder.get(k)}
    return {**folder, **added}


def _load_backbone_adding(backbone: nn.Module, state: dict[str, torch.Tensor]) -> None:
    """Load a folder's backbone weights; only the modules of `_ADDED_MODULE_KEYS` may be missing."""
    missing, unexpected = backbone.load_state_dict(state, strict=False)
    added = tuple(_ADDED_MODULE_KEYS.values())
    wrong = [k for k in missing if not k.startswith(added)] + list(unexpected)
    if wrong:
        raise UserError(f"task.options.init_from: backbone weights do not fit the model ({wrong[:3]} ...)")


_KIND_NAMES = {"online": "n online (MUSt3R)", "all_to_all": "n all-to-all (Pi3)"}


def backbone_sizes(config: Pano3DConfig) -> str:
    """'enc 1024-d x 24, dec 768-d x 12, patch 16, 512 px': the widths, depths and resolution."""
    cfg = config.typed_backbone_config()
    resolution = cfg.img_size if config.backbone == "online" else cfg.patch_size * cfg.pos_embed_grid
    return (
        f"enc {cfg.enc_embed_dim}-d x {cfg.enc_depth}, dec {cfg.dec_embed_dim}-d x {cfg.dec_depth}, "
        f"patch {cfg.patch_size}, {resolution} px"
    )


def _loss_metrics(named: dict[str, torch.Tensor]) -> dict[str, float]:
    return {f"loss_{key}": float(value.detach()) for key, value in named.items()}


def _to_device(value: Any, device: torch.device) -> Any:
    if torch.is_tensor(value):
        return value.to(device)
    if isinstance(value, dict):
        return {k: _to_device(v, device) for k, v in value.items()}
    if isinstance(value, list):
        return [_to_device(v, device) for v in value]
    return value
