"""Bad-input corpus for every CLI verb: exit code 2, one line on stderr, no traceback, no partial output.

Each case builds its bad input in a fresh folder and names the output it must leave untouched; the
output is snapshotted (every file and its bytes) before and after the run. The CLI runs in-process
(`pano3d.cli.main.main`); a few end-to-end cases use a subprocess.
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from support.reliability_support import (
    assert_user_error,
    folder_entries,
    png_header_only,
    run_cli,
    snapshot,
    write_image,
)

IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0


@dataclass
class Env:
    model: Path  # tiny online model folder
    model_a2a: Path  # tiny all-to-all model folder
    images: Path  # folder of 3 good 64x48 frames
    frames: np.ndarray  # (F, 48, 64, 3) uint8


@pytest.fixture(scope="session")
def env(tmp_path_factory) -> Env:
    from pano3d.data.synth.generate import generate_scene
    from pano3d.model import Pano3D
    from pano3d.model.config import pano3d_preset

    root = tmp_path_factory.mktemp("reliability")
    import torch

    torch.manual_seed(0)
    Pano3D(pano3d_preset("tiny")).save_pretrained(root / "model")
    Pano3D(pano3d_preset("tiny_all_to_all")).save_pretrained(root / "model_a2a")
    frames = generate_scene(3, frames=6, size=(64, 48)).images
    for i, frame in enumerate(frames[:3]):
        write_image(root / "images" / f"{i}.png", frame)
    return Env(root / "model", root / "model_a2a", root / "images", frames)


def predict_argv(inputs, out, model, *extra) -> list:
    inputs = inputs if isinstance(inputs, list) else [inputs]
    return ["predict", *inputs, "-o", out, "--model", model, "--resolution", "64", "--quiet", *extra]


# ---------------------------------------------------------------------------------------------- cases
# Each case: (tmp, env) -> (argv, output path that must stay untouched, words the message must contain).

CASES = {}


def case(name):
    def register(fn):
        CASES[name] = fn
        return fn

    return register


# ----- predict: inputs


@case("predict-missing-input")
def _(tmp, env):
    return predict_argv(tmp / "nope", tmp / "out", env.model), tmp / "out", ("nope", "no such file")


@case("predict-empty-folder")
def _(tmp, env):
    (tmp / "empty").mkdir()
    return predict_argv(tmp / "empty", tmp / "out", env.model), tmp / "out", ("empty", "no images")


@case("predict-folder-of-non-images")
def _(tmp, env):
    (tmp / "docs").mkdir()
    (tmp / "docs" / "notes.txt").write_text("hello")
    return predict_argv(tmp / "docs", tmp / "out", env.model), tmp / "out", ("no images",)


@case("predict-text-file-named-jpg")
def _(tmp, env):
    (tmp / "fake.jpg").write_text("this is not a JPEG")
    return predict_argv(tmp / "fake.jpg", tmp / "out", env.model), tmp / "out", ("fake.jpg", "not a readable")


@case("predict-empty-file-named-png")
def _(tmp, env):
    (tmp / "zero.png").write_bytes(b"")
    return predict_argv(tmp / "zero.png", tmp / "out", env.model), tmp / "out", ("zero.png",)


@case("predict-truncated-png")
def _(tmp, env):
    write_image(tmp / "full.png", env.frames[0])
    data = (tmp / "full.png").read_bytes()
    (tmp / "cut.png").write_bytes(data[: len(data) // 2])
    return predict_argv(tmp / "cut.png", tmp / "out", env.model), tmp / "out", ("cut.png", "truncated")


@case("predict-corrupt-jpeg")
def _(tmp, env):
    write_image(tmp / "ok.jpg", env.frames[0], quality=90)
    data = bytearray((tmp / "ok.jpg").read_bytes())
    (tmp / "bad.jpg").write_bytes(bytes(data[:200]) + bytes(range(256)) * 4)  # header + garbage, no EOI
    return predict_argv(tmp / "bad.jpg", tmp / "out", env.model), tmp / "out", ("bad.jpg",)


@case("predict-1x1-image")
def _(tmp, env):
    write_image(tmp / "dot.png", np.zeros((1, 1, 3), np.uint8))
    return predict_argv(tmp / "dot.png", tmp / "out", env.model), tmp / "out", ("1x1", "at least")


@case("predict-enormous-png-header")
def _(tmp, env):
    (tmp / "huge.png").write_bytes(png_header_only(100_000, 100_000))
    return predict_argv(tmp / "huge.png", tmp / "out", env.model), tmp / "out", ("huge.png", "too large")


@case("predict-one-bad-image-among-good")
def _(tmp, env):
    folder = tmp / "mixed"
    for i in range(2):
        write_image(folder / f"{i}.png", env.frames[i])
    (folder / "2.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    return predict_argv(folder, tmp / "out", env.model), tmp / "out", ("2.png",)


@case("predict-garbage-video")
def _(tmp, env):
    (tmp / "clip.mp4").write_bytes(random.Random(0).randbytes(4096))
    return predict_argv(tmp / "clip.mp4", tmp / "out", env.model), tmp / "out", ("clip.mp4", "video")


@case("predict-empty-video")
def _(tmp, env):
    (tmp / "clip.mov").write_bytes(b"")
    return predict_argv(tmp / "clip.mov", tmp / "out", env.model), tmp / "out", ("clip.mov",)


@case("predict-video-without-video-stream")
def _(tmp, env):
    import av

    path = tmp / "audio.mkv"
    with av.open(str(path), "w") as container:
        stream = container.add_stream("pcm_s16le", rate=8000)
        frame = av.AudioFrame.from_ndarray(np.zeros((1, 800), np.int16), format="s16", layout="mono")
        frame.rate = 8000
        for packet in stream.encode(frame):
            container.mux(packet)
        for packet in stream.encode(None):
            container.mux(packet)
    return predict_argv(path, tmp / "out", env.model), tmp / "out", ("audio.mkv", "video")


@case("predict-every-zero")
def _(tmp, env):
    return predict_argv(env.images, tmp / "out", env.model, "--every", "0"), tmp / "out", ("--every",)


@case("predict-max-frames-zero")
def _(tmp, env):
    return (
        predict_argv(env.images, tmp / "out", env.model, "--max-frames", "0"),
        tmp / "out",
        ("--max-frames",),
    )


@case("predict-fps-negative")
def _(tmp, env):
    return predict_argv(env.images, tmp / "out", env.model, "--fps", "-2"), tmp / "out", ("--fps",)


# ----- predict: models and checkpoints


@case("predict-unknown-model-name")
def _(tmp, env):
    return predict_argv(env.images, tmp / "out", "no-such-model"), tmp / "out", ("no-such-model", "available")


@case("predict-model-folder-without-files")
def _(tmp, env):
    (tmp / "m").mkdir()
    return predict_argv(env.images, tmp / "out", tmp / "m"), tmp / "out", ("config.json",)


@case("predict-model-config-garbage-json")
def _(tmp, env):
    (tmp / "m").mkdir()
    (tmp / "m" / "config.json").write_text("{not json")
    (tmp / "m" / "model.safetensors").write_bytes((env.model / "model.safetensors").read_bytes())
    return predict_argv(env.images, tmp / "out", tmp / "m"), tmp / "out", ("config.json",)


@case("predict-model-config-wrong-architecture")
def _(tmp, env):
    (tmp / "m").mkdir()
    config = json.loads((env.model / "config.json").read_text())
    config["architecture"] = "resnet"
    (tmp / "m" / "config.json").write_text(json.dumps(config))
    (tmp / "m" / "model.safetensors").write_bytes((env.model / "model.safetensors").read_bytes())
    return predict_argv(env.images, tmp / "out", tmp / "m"), tmp / "out", ("resnet",)


@case("predict-model-truncated-safetensors")
def _(tmp, env):
    (tmp / "m").mkdir()
    (tmp / "m" / "config.json").write_text((env.model / "config.json").read_text())
    data = (env.model / "model.safetensors").read_bytes()
    (tmp / "m" / "model.safetensors").write_bytes(data[: len(data) // 3])
    return predict_argv(env.images, tmp / "out", tmp / "m"), tmp / "out", ("model.safetensors",)


@case("predict-model-weights-of-another-architecture")
def _(tmp, env):
    (tmp / "m").mkdir()
    (tmp / "m" / "config.json").write_text((env.model / "config.json").read_text())
    (tmp / "m" / "model.safetensors").write_bytes((env.model_a2a / "model.safetensors").read_bytes())
    return predict_argv(env.images, tmp / "out", tmp / "m"), tmp / "out", ("model folder",)


@case("predict-bad-device")
def _(tmp, env):
    return predict_argv(env.images, tmp / "out", env.model, "--device", "potato"), tmp / "out", ("potato",)


# ----- predict: class files


@case("predict-classes-empty-file")
def _(tmp, env):
    (tmp / "c.txt").write_text("\n\n")
    return (
        predict_argv(env.images, tmp / "out", env.model, "--classes", tmp / "c.txt"),
        tmp / "out",
        ("empty",),
    )


@case("predict-classes-duplicates")
def _(tmp, env):
    (tmp / "c.txt").write_text("chair\ntable\nchair\n")
    argv = predict_argv(env.images, tmp / "out", env.model, "--classes", tmp / "c.txt")
    return argv, tmp / "out", ("duplicate", "chair")


@case("predict-classes-not-utf8")
def _(tmp, env):
    (tmp / "c.txt").write_bytes(b"chair\ntable\n" + "caf\xe9\n".encode("latin-1"))
    return (
        predict_argv(env.images, tmp / "out", env.model, "--classes", tmp / "c.txt"),
        tmp / "out",
        ("utf-8",),
    )


@case("predict-classes-very-long-name")
def _(tmp, env):
    (tmp / "c.txt").write_text("chair\n" + "x" * 5000 + "\n")
    return (
        predict_argv(env.images, tmp / "out", env.model, "--classes", tmp / "c.txt"),
        tmp / "out",
        ("5000",),
    )


@case("predict-classes-unknown-set")
def _(tmp, env):
    argv = predict_argv(env.images, tmp / "out", env.model, "--classes", "scannet9000")
    return argv, tmp / "out", ("scannet9000", "built-in")


# ----- predict: outputs


@case("predict-output-under-a-file")
def _(tmp, env):
    (tmp / "afile").write_text("keep me")
    return predict_argv(env.images, tmp / "afile" / "out", env.model), tmp / "afile", ("afile",)


@case("predict-output-is-a-file")
def _(tmp, env):
    (tmp / "out").write_text("keep me")
    return predict_argv(env.images, tmp / "out", env.model), tmp / "out", ("not a folder",)


@case("predict-output-is-a-fifo")
def _(tmp, env):
    os.mkfifo(tmp / "out")
    return predict_argv(env.images, tmp / "out", env.model), tmp / "out", ("not a folder",)


@case("predict-output-is-the-input-folder")
def _(tmp, env):
    photos = tmp / "photos"
    for i in range(3):
        write_image(photos / f"{i}.png", env.frames[i])
    (photos / "notes.txt").write_text("precious")
    # the photos (and notes.txt) must survive: the folder is not an earlier pano3d output
    return predict_argv(photos, photos, env.model), photos, ("contains the input", "delete the input")


@case("predict-output-is-a-non-empty-user-folder")
def _(tmp, env):
    (tmp / "home").mkdir()
    (tmp / "home" / "thesis.tex").write_text("precious")
    return predict_argv(env.images, tmp / "home", env.model), tmp / "home", ("not empty", "refusing")


# ----- predict: option values


@case("predict-min-confidence-nan")
def _(tmp, env):
    argv = predict_argv(env.images, tmp / "out", env.model, "--min-confidence", "nan")
    return argv, tmp / "out", ("--min-confidence",)


@case("predict-mask-threshold-above-one")
def _(tmp, env):
    argv = predict_argv(env.images, tmp / "out", env.model, "--mask-threshold", "2")
    return argv, tmp / "out", ("--mask-threshold", "[0, 1]")


@case("predict-object-threshold-negative")
def _(tmp, env):
    argv = predict_argv(env.images, tmp / "out", env.model, "--object-threshold", "-1")
    return argv, tmp / "out", ("--object-threshold",)


@case("predict-resolution-too-small")
def _(tmp, env):
    argv = ["predict", env.images, "-o", tmp / "out", "--model", env.model, "--quiet", "--resolution", "7"]
    return argv, tmp / "out", ("--resolution", "between")


@case("predict-resolution-enormous")
def _(tmp, env):
    argv = [
        "predict",
        env.images,
        "-o",
        tmp / "out",
        "--model",
        env.model,
        "--quiet",
        "--resolution",
        "100000",
    ]
    return argv, tmp / "out", ("--resolution", "4096")


@case("predict-max-pixels-zero")
def _(tmp, env):
    argv = [
        "predict",
        env.images,
        "-o",
        tmp / "out",
        "--model",
        env.model_a2a,
        "--quiet",
        "--max-pixels",
        "0",
    ]
    return argv, tmp / "out", ("--max-pixels",)


@case("predict-keyframes-zero")
def _(tmp, env):
    return predict_argv(env.images, tmp / "out", env.model, "--keyframes", "0"), tmp / "out", ("--keyframes",)


@case("predict-cuda-device-without-cuda")
def _(tmp, env):
    argv = predict_argv(env.images, tmp / "out", env.model, "--device", "cuda:99")
    return argv, tmp / "out", ("cuda:99",)


# ----- synth


@case("synth-size-not-wxh")
def _(tmp, env):
    return ["synth", tmp / "out", "--size", "64", "--quiet"], tmp / "out", ("--size", "WIDTHxHEIGHT")


@case("synth-size-zero")
def _(tmp, env):
    return ["synth", tmp / "out", "--size", "0x0", "--quiet"], tmp / "out", ("--size",)


@case("synth-size-enormous")
def _(tmp, env):
    return ["synth", tmp / "out", "--size", "100000x100000", "--quiet"], tmp / "out", ("--size", "4096")


@case("synth-scenes-zero")
def _(tmp, env):
    return ["synth", tmp / "out", "--scenes", "0", "--quiet"], tmp / "out", ("--scenes",)


@case("synth-frames-negative")
def _(tmp, env):
    return ["synth", tmp / "out", "--frames", "-3", "--quiet"], tmp / "out", ("--frames",)


@case("synth-scenes-not-a-number")
def _(tmp, env):
    return ["synth", tmp / "out", "--scenes", "many"], tmp / "out", ("--scenes",)


@case("synth-output-is-a-file")
def _(tmp, env):
    (tmp / "out").write_text("keep me")
    return ["synth", tmp / "out", "--size", "16x16", "--frames", "1", "--quiet"], tmp / "out", ("file",)


@case("synth-output-under-a-file")
def _(tmp, env):
    (tmp / "afile").write_text("keep me")
    argv = ["synth", tmp / "afile" / "out", "--size", "16x16", "--frames", "1", "--quiet"]
    return argv, tmp / "afile", ("afile",)


# ----- train


def _toy_config(tmp: Path, text: str | None = None) -> Path:
    path = tmp / "toy.yaml"
    path.write_text(text if text is not None else f"run_dir: {tmp / 'run'}\nsteps: 2\ntask:\n  name: toy\n")
    return path


@case("train-missing-config")
def _(tmp, env):
    return ["train", tmp / "nope.yaml"], tmp / "run", ("nope.yaml", "not found")


@case("train-config-invalid-yaml")
def _(tmp, env):
    return ["train", _toy_config(tmp, "steps: [1, 2\n")], tmp / "run", ("toy.yaml", "not valid")


@case("train-config-not-a-mapping")
def _(tmp, env):
    return ["train", _toy_config(tmp, "- 1\n- 2\n")], tmp / "run", ("mapping",)


@case("train-unknown-key")
def _(tmp, env):
    return ["train", _toy_config(tmp, "stepz: 3\n")], tmp / "run", ("stepz", "steps")


@case("train-bad-literal-value")
def _(tmp, env):
    argv = ["train", _toy_config(tmp), "precision=fp16"]
    return argv, tmp / "run", ("precision", "fp16", "allowed", "bf16")


@case("train-bad-nonfinite-policy")
def _(tmp, env):
    argv = ["train", _toy_config(tmp), "nonfinite=ignore"]
    return argv, tmp / "run", ("nonfinite", "allowed", "stop", "skip")


@case("train-bad-type")
def _(tmp, env):
    return ["train", _toy_config(tmp), "steps=lots"], tmp / "run", ("steps", "integer")


@case("train-bad-range")
def _(tmp, env):
    return ["train", _toy_config(tmp), "optim.lr=-1"], tmp / "run", ("optim.lr",)


@case("train-malformed-override")
def _(tmp, env):
    return ["train", _toy_config(tmp), "steps"], tmp / "run", ("key=value",)


@case("train-unknown-task")
def _(tmp, env):
    return ["train", _toy_config(tmp), "task.name=chess"], tmp / "run", ("task.name", "toy")


@case("train-resume-without-checkpoint")
def _(tmp, env):
    return ["train", _toy_config(tmp), "--resume"], tmp / "run", ("--resume", "no checkpoint")


@case("train-run-dir-under-a-file")
def _(tmp, env):
    (tmp / "afile").write_text("keep me")
    argv = ["train", _toy_config(tmp), f"run_dir={tmp / 'afile' / 'run'}"]
    return argv, tmp / "afile", ("run_dir", "afile")


@case("train-export-path-under-a-file-fails-before-training")
def _(tmp, env):
    (tmp / "afile").write_text("keep me")
    argv = ["train", _toy_config(tmp), f"export_path={tmp / 'afile' / 'm.safetensors'}"]
    return argv, tmp / "afile", ("export_path", "afile")  # and no run folder: nothing was trained


# ----- eval


@case("eval-no-arguments")
def _(tmp, env):
    return ["eval", "-o", tmp / "r.json"], tmp / "r.json", ("--data",)


@case("eval-missing-data-folder")
def _(tmp, env):
    (tmp / "pred").mkdir()
    return (
        ["eval", "--data", tmp / "nope", "--pred", tmp / "pred", "-o", tmp / "r.json"],
        tmp / "r.json",
        ("nope",),
    )


@case("eval-empty-data-folder")
def _(tmp, env):
    (tmp / "data").mkdir()
    (tmp / "pred").mkdir()
    argv = ["eval", "--data", tmp / "data", "--pred", tmp / "pred", "-o", tmp / "r.json", "--quiet"]
    return argv, tmp / "r.json", ("data",)


@case("eval-bad-shard")
def _(tmp, env):
    (tmp / "data").mkdir()
    argv = ["eval", "--data", tmp / "data", "--pred", tmp / "data", "--shard", "4/2"]
    return argv, tmp / "data", ("--shard",)


@case("eval-merge-garbage-json")
def _(tmp, env):
    (tmp / "a.json").write_text("{oops")
    return ["eval", "--merge", tmp / "a.json", "-o", tmp / "r.json"], tmp / "r.json", ("a.json",)


@case("eval-merge-not-a-report")
def _(tmp, env):
    (tmp / "a.json").write_text('{"format": "something-else"}')
    return ["eval", "--merge", tmp / "a.json", "-o", tmp / "r.json"], tmp / "r.json", ("a.json", "report")


@case("eval-merge-without-output")
def _(tmp, env):
    (tmp / "a.json").write_text("{}")
    return ["eval", "--merge", tmp / "a.json"], tmp / "a.json", ("-o",)


@case("eval-drop-in-without-gt")
def _(tmp, env):
    return ["eval", "scannet-instance", "--pred", tmp], tmp / "r.json", ("--gt",)


@case("eval-drop-in-missing-folders")
def _(tmp, env):
    argv = ["eval", "scannet-semantic", "--gt", tmp / "gt", "--pred", tmp / "pred", "-o", tmp / "r.json"]
    return argv, tmp / "r.json", ("does not exist",)


# ----- convert


@case("convert-missing-source")
def _(tmp, env):
    return ["convert", "must3r", tmp / "nope.pth", tmp / "out"], tmp / "out", ("nope.pth",)


@case("convert-garbage-pth")
def _(tmp, env):
    (tmp / "x.pth").write_bytes(random.Random(2).randbytes(2048))  # made the unpickler raise IndexError
    return ["convert", "must3r", tmp / "x.pth", tmp / "out"], tmp / "out", ("x.pth",)


@case("convert-source-is-a-folder")
def _(tmp, env):
    (tmp / "ckpt").mkdir()
    return ["convert", "must3r", tmp / "ckpt", tmp / "out"], tmp / "out", ("ckpt",)


@case("convert-pi3-pickle-refused")
def _(tmp, env):
    (tmp / "pi3.pth").write_bytes(b"\x80\x04K\x01.")
    return ["convert", "pi3", tmp / "pi3.pth", tmp / "out"], tmp / "out", ("safetensors",)


@case("convert-pi3-truncated-safetensors")
def _(tmp, env):
    data = (env.model / "model.safetensors").read_bytes()
    (tmp / "pi3.safetensors").write_bytes(data[:100])
    return ["convert", "pi3", tmp / "pi3.safetensors", tmp / "out"], tmp / "out", ("pi3.safetensors",)


@case("convert-pi3-wrong-weights")
def _(tmp, env):
    (tmp / "pi3.safetensors").write_bytes((env.model / "model.safetensors").read_bytes())
    return ["convert", "pi3", tmp / "pi3.safetensors", tmp / "out"], tmp / "out", ("pi3.safetensors",)


@case("convert-memory-mode-with-pi3")
def _(tmp, env):
    argv = ["convert", "pi3", tmp / "a.safetensors", tmp / "out", "--memory-mode", "kv"]
    return argv, tmp / "out", ("--memory-mode",)


@case("convert-output-contains-the-source")
def _(tmp, env):
    from conftest import FIXTURES

    (tmp / "ckpt").mkdir()
    (tmp / "ckpt" / "must3r.pth").write_bytes((FIXTURES / "must3r" / "checkpoint.pth").read_bytes())
    return (
        ["convert", "must3r", tmp / "ckpt" / "must3r.pth", tmp / "ckpt"],
        tmp / "ckpt",
        ("contains the input",),
    )


@case("convert-output-is-a-non-empty-user-folder")
def _(tmp, env):
    from conftest import FIXTURES

    (tmp / "docs").mkdir()
    (tmp / "docs" / "a.txt").write_text("keep")
    argv = ["convert", "must3r", FIXTURES / "must3r" / "checkpoint.pth", tmp / "docs"]
    return argv, tmp / "docs", ("not a model folder",)


# ----- query


@case("query-missing-output-folder")
def _(tmp, env):
    return ["query", tmp / "nope", "chair"], tmp / "nope", ("nope", "not found")


@case("query-corrupt-predictions")
def _(tmp, env):
    (tmp / "out").mkdir()
    (tmp / "out" / "predictions.npz").write_bytes(b"PK\x03\x04 not really a zip")
    return ["query", tmp / "out", "chair"], tmp / "out", ("predictions.npz",)


@case("query-empty-text")
def _(tmp, env):
    (tmp / "out").mkdir()
    return ["query", tmp / "out", "  "], tmp / "out", ("empty",)


# ----- demo


@case("demo-too-few-frames")
def _(tmp, env):
    return ["demo", "-o", tmp / "out", "--frames", "1", "--quiet"], tmp / "out", ("--frames",)


@case("demo-negative-scene")
def _(tmp, env):
    return ["demo", "-o", tmp / "out", "--scene", "-1", "--quiet"], tmp / "out", ("--scene",)


@case("demo-unknown-model")
def _(tmp, env):
    return ["demo", "-o", tmp / "out", "--model", "nope-model", "--quiet"], tmp / "out", ("nope-model",)


@case("demo-bad-size")
def _(tmp, env):
    argv = ["demo", "-o", tmp / "out", "--model", env.model, "--size", "big", "--quiet"]
    return argv, tmp / "out", ("--size",)


@case("demo-output-is-a-file")
def _(tmp, env):
    (tmp / "out").write_text("keep me")
    argv = ["demo", "-o", tmp / "out", "--model", env.model, "--frames", "2", "--size", "32x32", "--quiet"]
    return argv, tmp / "out", ("not a folder",)


NEEDS_FIX: dict[str, str] = {}  # cases that document a bug still to fix (xfail, strict)


@pytest.mark.parametrize(
    "name",
    [
        pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=NEEDS_FIX[n])) if n in NEEDS_FIX else n
        for n in sorted(CASES)
    ],
)
def test_bad_input_is_one_line_exit_2_and_leaves_no_output(name, tmp_path, env, capsys):
    argv, watched, fragments = CASES[name](tmp_path, env)
    before = snapshot(watched)
    entries_before = folder_entries(tmp_path)
    code, _, err = run_cli(argv, capsys)
    assert_user_error(code, err, *fragments)
    assert snapshot(watched) == before, f"{watched} changed"
    leftovers = set(folder_entries(tmp_path)) - set(entries_before)
    assert not leftovers, f"left behind: {sorted(leftovers)}"


def test_the_corpus_is_large_enough():
    assert len(CASES) >= 30


@pytest.mark.skipif(IS_ROOT, reason="runs as root: chmod 000 does not block reads for root")
def test_unreadable_image_and_class_file(tmp_path, env, capsys):
    image = write_image(tmp_path / "locked.png", env.frames[0])
    image.chmod(0)
    code, _, err = run_cli(predict_argv(image, tmp_path / "out", env.model), capsys)
    assert_user_error(code, err, "locked.png", "permission")
    classes = tmp_path / "c.txt"
    classes.write_text("chair\n")
    classes.chmod(0)
    code, _, err = run_cli(
        predict_argv(env.images, tmp_path / "out", env.model, "--classes", classes), capsys
    )
    assert_user_error(code, err, "c.txt")
    assert not (tmp_path / "out").exists()


@pytest.mark.skipif(IS_ROOT, reason="runs as root: a read-only folder is still writable for root")
def test_read_only_output_parent(tmp_path, env, capsys):
    parent = tmp_path / "ro"
    parent.mkdir()
    parent.chmod(0o500)
    try:
        code, _, err = run_cli(predict_argv(env.images, parent / "out", env.model), capsys)
    finally:
        parent.chmod(0o700)
    assert_user_error(code, err, "ro")
    assert list(parent.iterdir()) == []


def test_unreadable_path_simulated_with_folder_as_file(tmp_path, env, capsys):
    """Root can read chmod-000 files, so a folder named like an image stands in for 'cannot read'."""
    (tmp_path / "shot.png").mkdir()
    (tmp_path / "classes.txt").mkdir()
    code, _, err = run_cli(predict_argv(tmp_path / "shot.png", tmp_path / "out", env.model), capsys)
    assert_user_error(code, err, "shot.png")
    argv = predict_argv(env.images, tmp_path / "out", env.model, "--classes", tmp_path / "classes.txt")
    code, _, err = run_cli(argv, capsys)
    assert_user_error(code, err, "classes.txt")
    assert not (tmp_path / "out").exists()


def test_full_disk_during_predict_is_a_user_error_and_keeps_the_old_output(
    tmp_path, env, capsys, monkeypatch
):
    """ENOSPC while writing (as on a full disk) -> one line, exit 2, previous OUT untouched, no temp left."""
    import errno

    import pano3d.export.writer as writer

    out = tmp_path / "out"
    code, _, err = run_cli(predict_argv(env.images, out, env.model), capsys)
    assert code == 0, err
    before = snapshot(out)

    def full_disk(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(writer, "write_glb", full_disk)
    code, _, err = run_cli(predict_argv(env.images, out, env.model), capsys)
    assert_user_error(code, err, "space")
    assert snapshot(out) == before
    assert folder_entries(tmp_path) == ["out"]


def test_output_to_dev_full_is_refused_without_replacing_the_device(tmp_path, capsys, monkeypatch):
    """-o /dev/full (a device, not a file) is refused before any write; the device node stays."""
    import pano3d.utils.atomic as atomic

    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full")
    real_replace = os.replace

    def guarded_replace(src, dst):  # belt and braces: never let the test clobber /dev/full
        assert not str(dst).startswith("/dev/"), f"would replace {dst}"
        return real_replace(src, dst)

    monkeypatch.setattr(atomic.os, "replace", guarded_replace)
    from pano3d.errors import UserError
    from pano3d.utils.atomic import atomic_write_text

    with pytest.raises(UserError, match="/dev/full"):
        atomic_write_text("/dev/full", "data")
    assert Path("/dev/full").is_char_device()
    assert not [p for p in Path("/dev").iterdir() if p.name.startswith(".full.")]


# ---------------------------------------------------------------------------------------------- must work


def _predict_ok(inputs, out, env, capsys, *extra):
    code, stdout, err = run_cli(predict_argv(inputs, out, env.model, *extra), capsys)
    assert code == 0, err
    from pano3d.prediction import Prediction

    return Prediction.load(out)


def test_mixed_sizes_orientations_16bit_cmyk_and_duplicates_work(tmp_path, env, capsys):
    folder = tmp_path / "odd"
    frames = env.frames
    write_image(folder / "01_landscape.png", frames[0])
    write_image(folder / "02_portrait.png", np.ascontiguousarray(np.rot90(frames[1])))  # 48x64
    write_image(folder / "03_bigger.jpg", Image.fromarray(frames[2]).resize((96, 72)), quality=90)
    gray16 = (frames[3].mean(axis=-1) * 257).astype(np.uint16)
    write_image(folder / "04_gray16.png", Image.fromarray(gray16))  # mode I;16
    write_image(folder / "05_cmyk.jpg", Image.fromarray(frames[4]).convert("CMYK"), quality=90)
    write_image(folder / "06_duplicate.png", frames[0])
    exif = Image.Exif()
    exif[0x0112] = 6  # rotate 90 on display
    write_image(folder / "07_exif_rotated.jpg", Image.fromarray(frames[5]), exif=exif, quality=90)
    prediction = _predict_ok(folder, tmp_path / "out", env, capsys)
    assert prediction.num_frames == 7
    assert prediction.frame_names[:2] == ["01_landscape", "02_portrait"]
    assert np.isfinite(prediction.points).all()
    assert np.isfinite(prediction.camera_poses).all()


def test_a_single_image_gives_a_monocular_reconstruction(tmp_path, env, capsys):
    """One view works: one pointmap (depth from a single image), one camera, and a note saying so.

    The pose is whatever the pointmap implies (a trained model puts the world in the first camera's
    frame, i.e. the identity); with the random-weight test model only finiteness is checked.
    """
    write_image(tmp_path / "only.png", env.frames[0])
    prediction = _predict_ok(tmp_path / "only.png", tmp_path / "out", env, capsys)
    assert prediction.num_frames == 1
    assert any("single view" in note for note in prediction.notes)
    assert np.isfinite(prediction.camera_poses).all() and np.isfinite(prediction.points).all()
    assert (tmp_path / "out" / "points.ply").stat().st_size > 0


def test_too_many_frames_for_all_to_all_attention(tmp_path, env, capsys, monkeypatch):
    """Above the all-to-all token limit: a clear message naming the fix, nothing written.

    The limit is lowered (instead of decoding hundreds of frames) by swapping the options class the
    CLI builds; the check itself is the predictor's.
    """
    from dataclasses import dataclass

    import pano3d.inference.predictor as predictor

    @dataclass
    class SmallLimit(predictor.PredictOptions):
        max_tokens_all_to_all: int = 40

    monkeypatch.setattr(predictor, "PredictOptions", SmallLimit)
    argv = ["predict", env.images, "-o", tmp_path / "out", "--model", env.model_a2a, "--quiet"]
    argv += ["--max-pixels", "3072"]
    code, _, err = run_cli(argv, capsys)
    assert_user_error(code, err, "tokens", "above the limit", "--max-frames")
    assert not (tmp_path / "out").exists()


def test_frame_names_cannot_escape_the_output_folder(tmp_path, env, capsys):
    """Names from user files ('..', separators, hidden names) become safe stems inside OUT."""
    folder = tmp_path / "in"
    for i, name in enumerate(["...x.png", ".hidden.png", "a b&c.png", "..%2F..%2Fetc.png"]):
        write_image(folder / name, env.frames[i], format="PNG")
    out = tmp_path / "deep" / "out"
    _predict_ok(folder, out, env, capsys)
    assert folder_entries(tmp_path) == ["deep", "in"]
    assert folder_entries(tmp_path / "deep") == ["out"]
    written = [p for p in out.rglob("*") if p.is_file()]
    assert all(not p.name.startswith(".") for p in written)
    assert all(out.resolve() in p.resolve().parents for p in written)


def test_frame_file_stems_of_traversal_names():
    from pano3d.export.names import frame_file_stems

    stems = frame_file_stems(["../../x", "..\\..\\evil", "/etc/passwd", "..", ".", "", "a/../../b", "x"])
    assert len(set(s.lower() for s in stems)) == len(stems)
    for stem in stems:
        assert "/" not in stem and "\\" not in stem and stem not in ("", ".", "..")
        assert not stem.startswith(".")


def test_script_in_class_name_is_escaped_in_the_viewer(tmp_path, env, capsys):
    classes = tmp_path / "classes.txt"
    classes.write_text('chair\n<script>alert("x")</script>\n../../etc/passwd\n')
    _predict_ok(env.images, tmp_path / "out", env, capsys, "--classes", classes)
    html = (tmp_path / "out" / "viewer.html").read_text(encoding="utf-8")
    assert '<script>alert("x")</script>' not in html
    assert "alert" in html  # the name is there, escaped
    assert not Path("/etc/passwd.png").exists()
    # no network: no remote scripts / styles / images / fonts, no fetch, XHR, sockets or beacons
    import re

    assert not re.search(r"""(src|href|action)\s*=\s*["']?\s*(https?:)?//""", html, re.I)
    assert not re.search(r"""url\(\s*["']?(https?:)?//""", html, re.I)
    assert not re.search(r"@import", html)
    for marker in ("fetch(", "XMLHttpRequest", "WebSocket", "sendBeacon", "EventSource"):
        assert marker not in html, marker
    written = [p for p in (tmp_path / "out").rglob("*") if p.is_file()]
    assert all((tmp_path / "out").resolve() in p.resolve().parents for p in written)


# ---------------------------------------------------------------------------------------------- end to end


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["predict", "/nonexistent/a.jpg", "-o", "{tmp}/out", "--quiet"], "no such file"),
        (["synth", "{tmp}/out", "--size", "axb"], "--size"),
    ],
)
def test_subprocess_exit_2_one_line(argv, fragment, tmp_path):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("PANO3D_DEBUG", None)
    result = subprocess.run(
        [sys.executable, "-m", "pano3d", *argv], capture_output=True, text=True, env=env, timeout=120
    )
    assert_user_error(result.returncode, result.stderr, fragment)
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------------- determinism


def test_predict_twice_gives_byte_identical_outputs(tmp_path, env, capsys):
    """Same inputs, model and options -> the same bytes (predictions.npz, points.ply, the viewer, ...)."""
    for out in ("a", "b"):
        code, _, err = run_cli(predict_argv(env.images, tmp_path / out, env.model), capsys)
        assert code == 0, err
    a, b = snapshot(tmp_path / "a"), snapshot(tmp_path / "b")
    assert a["predictions.npz"] == b["predictions.npz"]
    assert a["points.ply"] == b["points.ply"]
    assert a == b


@pytest.mark.parametrize("interrupt", [KeyboardInterrupt, RuntimeError])
def test_interrupt_during_save_keeps_the_previous_output(tmp_path, env, capsys, monkeypatch, interrupt):
    """Ctrl-C (or a crash) half-way through writing OUT leaves the previous OUT byte-identical."""
    import pano3d.export.writer as writer

    out = tmp_path / "out"
    code, _, err = run_cli(predict_argv(env.images, out, env.model), capsys)
    assert code == 0, err
    before = snapshot(out)
    other = tmp_path / "other"  # different input, so a mix of old and new files would show
    for i in range(3, 6):
        write_image(other / f"{i}.png", env.frames[i])

    def stop_mid_save(*args, **kwargs):
        raise interrupt("stopped while writing the GLB files")

    monkeypatch.setattr(writer, "write_glb", stop_mid_save)  # after points.ply and predictions.npz
    code, _, err = run_cli(predict_argv(other, out, env.model), capsys)
    assert code == (130 if interrupt is KeyboardInterrupt else 1)
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert snapshot(out) == before
    assert folder_entries(tmp_path) == ["other", "out"]  # no temp folder left next to OUT


def test_interrupt_during_first_save_leaves_no_output(tmp_path, env, capsys, monkeypatch):
    import pano3d.export.writer as writer

    def stop(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(writer, "write_colmap", stop)
    code, _, err = run_cli(predict_argv(env.images, tmp_path / "out", env.model), capsys)
    assert code == 130 and "interrupted" in err
    assert folder_entries(tmp_path) == []


def _write_video(path: Path, frames: np.ndarray, fps: int = 10) -> Path:
    import av

    with av.open(str(path), "w") as container:
        stream = container.add_stream("mpeg4", rate=fps)
        stream.height, stream.width = frames.shape[1:3]
        stream.pix_fmt = "yuv420p"
        for frame in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode(None):
            container.mux(packet)
    return path


def test_video_input_works_and_frame_names_are_safe(tmp_path, env, capsys):
    video = _write_video(tmp_path / "clip name.mp4", env.frames)
    prediction = _predict_ok(video, tmp_path / "out", env, capsys, "--every", "2")
    assert prediction.num_frames == 3
    assert prediction.frame_names == ["clip_name_000000", "clip_name_000002", "clip_name_000004"]


def test_existing_output_and_empty_folder_are_replaced(tmp_path, env, capsys):
    """An earlier predict output (it has predictions.npz) or an empty folder may be (re)written."""
    (tmp_path / "empty").mkdir()
    _predict_ok(env.images, tmp_path / "empty", env, capsys)
    first = snapshot(tmp_path / "empty")
    write_image(tmp_path / "one" / "x.png", env.frames[4])
    prediction = _predict_ok(tmp_path / "one", tmp_path / "empty", env, capsys)
    assert prediction.num_frames == 1 and snapshot(tmp_path / "empty") != first
    assert folder_entries(tmp_path) == ["empty", "one"]


@pytest.mark.skipif(not Path("/dev/full").is_char_device(), reason="no /dev/full")
@pytest.mark.parametrize("verb", ["predict", "synth"])
def test_cli_output_dev_full_is_refused_before_writing(verb, tmp_path, env, capsys, monkeypatch):
    import pano3d.utils.atomic as atomic

    def no_temp_in_dev(*args, dir=None, **kwargs):  # never create anything in /dev, even on a regression
        raise AssertionError(f"would create a temporary folder in {dir}")

    monkeypatch.setattr(atomic.tempfile, "mkdtemp", no_temp_in_dev)
    if verb == "predict":
        argv = predict_argv(env.images, "/dev/full", env.model)
    else:
        argv = ["synth", "/dev/full", "--size", "16x16", "--frames", "1", "--quiet"]
    code, _, err = run_cli(argv, capsys)
    assert_user_error(code, err, "/dev/full")
    assert Path("/dev/full").is_char_device()
