"""`pano3d synth` command line."""

from __future__ import annotations

import json
import subprocess
import sys

from pano3d.cli.main import main
from pano3d.data.reader import SceneFolder


def test_synth_writes_the_documented_layout(tmp_path, capsys):
    out = tmp_path / "data"
    assert main(["synth", str(out), "--scenes", "1", "--frames", "3", "--size", "40x30", "--quiet"]) == 0
    scene = out / "scene_0000"
    for sub, ext in (
        ("color", "png"),
        ("depth", "png"),
        ("label", "png"),
        ("instance", "png"),
        ("pose", "txt"),
    ):
        assert {p.name for p in (scene / sub).iterdir()} == {f"{i}.{ext}" for i in range(3)}, sub
    assert {f"{i}.txt" for i in range(3)} <= {p.name for p in (scene / "intrinsic").iterdir()}
    meta = json.loads((scene / "meta.json").read_text())
    assert meta["num_frames"] == 3 and (meta["width"], meta["height"]) == (40, 30)
    assert meta["index"] == 0 and meta["dataset_seed"] == 0
    assert (scene / meta["mesh"]).is_file() and meta["mesh"] == "scene_0000_vh_clean_2.labels.ply"
    assert "wrote 1 scene" in capsys.readouterr().out


def test_synth_jpeg_and_no_mesh(tmp_path):
    out = tmp_path / "data"
    assert (
        main(
            ["synth", str(out), "--frames", "2", "--size", "32x24", "--format", "jpg", "--no-mesh", "--quiet"]
        )
        == 0
    )
    scene = out / "scene_0000"
    assert (scene / "color" / "0.jpg").is_file() and not list(scene.glob("*.ply"))
    assert json.loads((scene / "meta.json").read_text())["mesh"] is None
    sample = SceneFolder(scene).read([1])
    assert sample["images"].shape == (1, 3, 24, 32)


def test_bad_input_is_one_line_exit_2(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for args in (["--size", "64by48"], ["--scenes", "0"], ["--workers", "0"], ["--frames", "0"]):
        assert main(["synth", str(tmp_path / "o"), *args]) == 2, args
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and err.startswith("pano3d synth: error:")
    assert main(["synth", str(blocker), "--quiet"]) == 2
    assert str(blocker) in capsys.readouterr().err


def test_subprocess_error_has_no_traceback(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "pano3d", "synth", str(tmp_path), "--size", "0x0"],
                          capture_output=True, text=True)  # fmt: skip
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
