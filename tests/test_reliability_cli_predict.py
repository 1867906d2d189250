"""Bad-input corpus of `pano3d predict`: exit code 2, one line on stderr, no traceback, no partial output."""

from __future__ import annotations

import json
import os
import random

import numpy as np
import pytest

from support.reliability_cases import Cases, predict_argv
from support.reliability_support import (
    png_header_only,
    write_image,
)

CASES = Cases()
case = CASES.case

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


@pytest.mark.parametrize("name", CASES.params())
def test_bad_input_is_one_line_exit_2_and_leaves_no_output(name, tmp_path, env, capsys):
    CASES.check(name, tmp_path, env, capsys)


def test_the_corpus_covers_the_verb():
    assert len(CASES.cases) >= 41
