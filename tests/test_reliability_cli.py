"""CLI reliability beyond the per-verb bad-input corpora (tests/test_reliability_cli_<verb>.py):
unreadable and full outputs, inputs that must work, subprocess runs, determinism and interrupted saves.
"""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from support.reliability_cases import IS_ROOT, predict_argv
from support.reliability_support import (
    assert_user_error,
    folder_entries,
    run_cli,
    snapshot,
    write_image,
)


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

    monkeypatch.setattr(writer, "write_scene_glbs", full_disk)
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

    monkeypatch.setattr(writer, "write_scene_glbs", stop_mid_save)  # after points.ply and predictions.npz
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
