"""`pano3d eval --model` on a freshly generated procedural scene, for the end-to-end tests."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from pano3d.cli.main import main
from pano3d.model import Pano3D
from pano3d.model.config import pano3d_preset


def eval_model_on_synth(model: str | Path, root: Path, size: str, frames: int = 4) -> tuple[dict, Path]:
    """`pano3d synth` one scene of `frames` frames at `size` ("WxH") under root/data, then
    `pano3d eval --data root/data --model MODEL --protocol all` -> (the JSON report, root/data);
    asserts every protocol is in the aggregate and the report records what ran (fp32 by default)."""
    data = root / "data"
    synth = ["synth", str(data), "--scenes", "1", "--frames", str(frames), "--size", size, "--quiet"]
    assert main(synth) == 0
    report_path = root / "metrics.json"
    argv = ["eval", "--data", str(data), "--model", str(model), "--protocol", "all"]
    assert main([*argv, "-o", str(report_path), "--quiet"]) == 0
    report = json.loads(report_path.read_text())
    assert {"unite", "iggt", "pq", "cameras"} <= set(report["aggregate"])
    ran = report["run"]["prediction"]
    assert ran["model_hash"].startswith("sha256:") and ran["precision_requested"] == "fp32"
    assert report["run"]["cpu_flags"] is not None
    return report, data


def tiny_model_and_scene(root: Path, frames: int, size: str) -> tuple[Path, Path]:
    """A random-weight tiny Pano3D (seed 0) saved under root/model and one procedural scene of
    `frames` frames at `size` under root/data -> (model folder, data folder)."""
    torch.manual_seed(0)
    model = Pano3D(pano3d_preset("tiny")).save_pretrained(root / "model")
    synth = ["synth", str(root / "data"), "--scenes", "1", "--frames", str(frames), "--size", size, "--quiet"]
    assert main(synth) == 0
    return Path(model), root / "data"
