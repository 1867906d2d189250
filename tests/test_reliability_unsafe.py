"""Unsafe files: no code runs because of a file a user was given; paths from files stay inside.

Covered elsewhere and not repeated here: a crafted pickle in a MUSt3R `.pth` via
`pano3d convert must3r` (test_convert_must3r::test_malicious_pickle_is_refused_without_running),
constructor strings parsed, never evaluated (test_convert_must3r::
test_constructor_strings_are_parsed_not_evaluated), the Mask2Former `.pkl` restricted unpickler
(test_model_mask2former_init::test_restricted_unpickler_refuses_code and
test_payload_hidden_in_an_object_array_is_refused), HTML escaping of names in the viewer
(test_viewer), Pi3 never opening pickles (test_reliability_cli: convert-pi3-pickle-refused).
"""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import torch
from PIL import Image

from pano3d.errors import UserError
from support.reliability_support import assert_user_error, run_cli, snapshot
from support.train_support import toy_config, write_config


class _TouchOnUnpickle:
    """Unpickling this would create `target` (a stand-in for any code a pickle can run)."""

    def __init__(self, target: str) -> None:
        self.target = target

    def __reduce__(self):
        return (open, (self.target, "w"))


def test_train_resume_refuses_a_crafted_state_pickle(tmp_path, capsys):
    from pano3d.train.trainer import Trainer

    cfg = toy_config(tmp_path / "run", steps=4, checkpoint={"every": 2, "keep_last": 2})
    Trainer(cfg).fit()
    checkpoint = tmp_path / "run" / "checkpoints" / "step-00000004"
    marker = tmp_path / "pwned"
    torch.save({"step": 4, "epoch": 0, "batch_in_epoch": 4, "x": _TouchOnUnpickle(str(marker))},
               checkpoint / "state.pt")  # fmt: skip
    config = write_config(toy_config(tmp_path / "run", steps=8), tmp_path / "cfg.yaml")
    before = snapshot(tmp_path / "run")
    code, _, err = run_cli(["train", config, "--resume"], capsys)
    assert_user_error(code, err, "refusing to load", "state.pt")
    assert not marker.exists()
    assert snapshot(tmp_path / "run") == before


def test_train_resume_with_a_truncated_checkpoint_is_a_user_error(tmp_path, capsys):
    from pano3d.train.trainer import Trainer

    Trainer(toy_config(tmp_path / "run", steps=2, checkpoint={"every": 1, "keep_last": 2})).fit()
    weights = tmp_path / "run" / "checkpoints" / "step-00000002" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:50])
    config = write_config(toy_config(tmp_path / "run", steps=4), tmp_path / "cfg.yaml")
    code, _, err = run_cli(["train", config, "--resume"], capsys)
    assert_user_error(code, err, "model.safetensors", "step-00000002")


def test_init_weights_that_are_not_safetensors_are_refused(tmp_path, capsys):
    marker = tmp_path / "pwned"
    bogus = tmp_path / "init.safetensors"
    bogus.write_bytes(pickle.dumps(_TouchOnUnpickle(str(marker))))
    config = write_config(toy_config(tmp_path / "run", steps=2, init_weights=str(bogus)), tmp_path / "c.yaml")
    code, _, err = run_cli(["train", config], capsys)
    assert_user_error(code, err, "init_weights", "init.safetensors")
    assert not marker.exists()


def test_predictions_npz_with_a_pickled_object_is_refused(tmp_path, capsys):
    """`pano3d query` reads predictions.npz with allow_pickle=False: an object array is refused."""
    marker = tmp_path / "pwned"
    out = tmp_path / "out"
    out.mkdir()
    payload = np.empty(1, dtype=object)
    payload[0] = _TouchOnUnpickle(str(marker))
    np.savez(out / "predictions.npz", format_version=np.array(1), images=payload)
    before = snapshot(out)
    code, _, err = run_cli(["query", out, "chair"], capsys)
    assert_user_error(code, err, "predictions.npz")
    assert not marker.exists()
    assert snapshot(out) == before


@pytest.mark.parametrize("class_set", ["../../../etc/passwd", "/etc/hostname", "C:\\\\x.txt", "classes.txt"])
def test_meta_json_class_set_must_be_a_built_in_name(tmp_path, class_set):
    """A dataset's meta.json names a class set; a path there could read any file, so only built-ins."""
    from pano3d.data.reader import SceneFiles
    from pano3d.eval.dataset_io import _class_info

    scene = tmp_path / "scene"
    (scene / "depth").mkdir(parents=True)  # a scene folder: SceneFiles lists its frames from depth/
    Image.fromarray(np.zeros((2, 2), np.uint16)).save(scene / "depth" / "0.png")
    (scene / "classes.txt").write_text("chair\n")
    (scene / "meta.json").write_text(json.dumps({"class_set": class_set}))
    with pytest.raises(UserError, match="not a built-in class set"):
        _class_info(SceneFiles(scene), None)
    (scene / "meta.json").write_text(json.dumps({"class_set": "ScanNet20"}))
    assert len(_class_info(SceneFiles(scene), None)[1]) == 20


def test_meta_json_that_is_not_an_object_is_a_user_error(tmp_path):
    from pano3d.data.reader import SceneFiles
    from pano3d.eval.dataset_io import _class_info

    (tmp_path / "meta.json").write_text("[1, 2]")
    with pytest.raises(UserError, match="JSON object"):
        _class_info(SceneFiles(tmp_path), None)
