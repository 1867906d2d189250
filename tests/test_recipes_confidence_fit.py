"""pano3d.recipes.confidence_fit (phase D): the confidence rows refit to the exported points' errors,
with eval's own prediction, alignment and AUROC."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pano3d.backbones.online.pointmap_head import LinearPointmapHead
from pano3d.cli.main import main as cli_main
from pano3d.eval.run import EvalRun, ModelPredictions, evaluate_dataset
from pano3d.inference.predictor import PredictOptions
from pano3d.model import Pano3D, read_provenance
from pano3d.model.config import pano3d_preset
from pano3d.recipes import confidence_fit as fitc


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    root = tmp_path_factory.mktemp("fitc")
    torch.manual_seed(0)
    Pano3D(pano3d_preset("tiny")).save_pretrained(root / "model")
    argv = ["synth", str(root / "data"), "--scenes", "3", "--frames", "4", "--size", "64x48", "--quiet"]
    assert cli_main(argv) == 0
    return root


def test_patch_order_is_the_heads_pixel_order():
    torch.manual_seed(1)
    head = LinearPointmapHead(dim=8, patch_size=4)
    tokens = torch.randn(1, 3 * 2, 8)  # a 12 x 8 image: 3 x 2 tokens
    raw = head(tokens, (12, 8))[0, ..., 6].detach().numpy()
    rows = head.confidence_rows
    expected = (tokens[0] @ head.proj.weight[rows].T + head.proj.bias[rows]).detach().numpy()
    np.testing.assert_allclose(fitc.to_patches(raw, 4), expected, rtol=1e-5, atol=1e-6)


def test_fit_recovers_a_linear_log_error():
    rng = np.random.default_rng(0)
    tokens = rng.normal(size=(2000, 6))
    direction = rng.normal(size=(6, 4))
    errors = np.exp(tokens @ direction + 0.1 * rng.normal(size=(2000, 4)))
    scene = np.repeat(np.arange(4), 500)
    result = fitc.fit(tokens, errors, scene)
    assert result["ridge"] in fitc.RIDGE_GRID
    score = -(tokens @ result["weight"] + result["bias"])
    assert fitc.mean_auroc(score, errors, scene) > 0.95
    assert fitc.mean_auroc(-score, errors, scene) < 0.05


def test_scene_samples_pair_each_view_with_its_own_tokens(assets):
    model = Pano3D.from_pretrained(assets / "model")
    head = fitc.pointmap_head(model)
    predict = ModelPredictions(model, PredictOptions(precision="fp32", progress=False))
    tokens, errors, confidence = fitc.scene_samples(predict, head, assets / "data" / "scene_0000")
    rows = head.confidence_rows
    raw = tokens @ head.proj.weight[rows].detach().numpy().T + head.proj.bias[rows].detach().numpy()
    np.testing.assert_allclose(1.0 + np.exp(raw), confidence, rtol=1e-4)
    assert errors.shape == confidence.shape and np.isfinite(errors).mean() > 0.5


def test_the_fit_scores_points_exactly_as_the_iggt_report(assets):
    """Phase D's errors and AUROC are eval's: the AUROC it reports for the model's own confidence
    equals the confidence AUROC of `pano3d eval --model --protocol iggt` on the same scenes."""
    model = Pano3D.from_pretrained(assets / "model")
    options = PredictOptions(precision="fp32", progress=False)
    head = fitc.pointmap_head(model)
    scenes = sorted((assets / "data").glob("scene_*"))
    parts = [fitc.scene_samples(ModelPredictions(model, options), head, d) for d in scenes]
    _, errors, confidence = (np.concatenate(p) for p in zip(*parts))
    scene = np.concatenate([np.full(len(p[0]), i) for i, p in enumerate(parts)])
    run = EvalRun(data=assets / "data", predict=ModelPredictions(model, options), protocols=("iggt",),
                  progress=False)  # fmt: skip
    expected = evaluate_dataset(run)["aggregate"]["iggt"]["confidence"]["auroc"]
    assert fitc.mean_auroc(confidence, errors, scene) == pytest.approx(expected, abs=1e-9)


def test_fit_confidence_changes_only_the_confidence_rows(assets, tmp_path):
    out = tmp_path / "fitted"
    lines = []
    record = fitc.fit_confidence(assets / "model", assets / "data", 3, out, log=lines.append)
    assert len(lines) == 3
    before, after = Pano3D.from_pretrained(assets / "model"), Pano3D.from_pretrained(out)
    head = fitc.pointmap_head(after)
    fitc.check_only_confidence_rows_changed(after, head, before.state_dict())
    rows = head.confidence_rows
    assert not torch.equal(head.proj.weight[rows], fitc.pointmap_head(before).proj.weight[rows])
    stored = read_provenance(out)["confidence_fit"]
    assert stored == record and record["scenes"] == 3 and str(record["ridge"]) in record["validation_auroc"]
    assert not record["data"].startswith("/")  # relative to the repository
