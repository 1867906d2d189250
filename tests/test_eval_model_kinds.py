"""`pano3d eval --model` scores the cameras of every model kind: the shipped default and converted
MUSt3R / Pi3 folders (PanSt3R and the tiny Pano3D presets: the end-to-end tests through
`support.eval_support`), with the runtime options of `pano3d predict` recorded in the report."""

from __future__ import annotations

import json

import pytest

from pano3d.cli.main import main
from pano3d.model.fingerprint import model_folder_hash
from pano3d.utils.provenance import folder_hash


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("kinds") / "data"
    argv = ["synth", str(root), "--scenes", "1", "--frames", "3", "--size", "56x42", "--quiet", "--no-mesh"]
    assert main(argv) == 0
    return root


def _cameras_report(data, model, out, *extra) -> dict:
    argv = ["eval", "--data", str(data), "--model", str(model), "--protocol", "cameras", "-o", str(out)]
    assert main([*argv, "--quiet", *extra]) == 0
    report = json.loads(out.read_text())
    cameras = report["aggregate"]["cameras"]
    assert cameras["pairs"] == 3 and 0 <= cameras["rra_30"] <= 100 and cameras["focal_error_percent"] >= 0
    return report


@pytest.mark.parametrize("kind", ["must3r", "pi3"])
def test_converted_folders(kind, data, fixtures_dir, tmp_path):
    source = fixtures_dir / kind / ("checkpoint.pth" if kind == "must3r" else "model.safetensors")
    folder = tmp_path / kind
    assert main(["convert", kind, str(source), str(folder)]) == 0
    report = _cameras_report(data, folder, tmp_path / "m.json", "--max-pixels", "3000", "--resolution", "56")
    ran = report["run"]["prediction"]
    assert ran["model_hash"] == folder_hash(folder) and ran["precision_requested"] == "fp32"
    assert ran["max_pixels"] == 3000 and ran["resolution"] == 56
    assert any(p.startswith("precision fp32") for p in ran["precision_used"])


def test_shipped_default_with_a_requested_precision(data, tmp_path):
    report = _cameras_report(data, "pano3d-synth-small", tmp_path / "m.json", "--precision", "bf16")
    ran = report["run"]["prediction"]
    assert ran["model_hash"] == model_folder_hash("pano3d-synth-small")
    assert ran["precision_requested"] == "bf16"
    assert ran["precision_used"] and ran["device"] == "cpu"


def test_runtime_option_errors(data, tmp_path, capsys):
    argv = ["eval", "--data", str(data), "--model", "pano3d-synth-small", "--quiet"]
    assert main([*argv, "--device", "cuda:7"]) == 2
    assert main([*argv, "--max-pixels", "3"]) == 2
    assert main(["eval", "--data", str(data), "--pred", str(tmp_path), "--precision", "bf16", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and "--device" in err[0] and "--max-pixels" in err[1]
    assert "--precision apply to --model only" in err[2]
