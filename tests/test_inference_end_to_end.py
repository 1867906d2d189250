"""`pano3d predict / query / eval --model / demo` end to end with random-weight tiny models."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

import pano3d
from pano3d.cli.main import main
from pano3d.data.synth.generate import generate_scene
from pano3d.export.pointcloud import panoptic_semantic
from pano3d.inference.inputs import InputFrames
from pano3d.model import Pano3D
from pano3d.model.config import pano3d_preset
from pano3d.prediction import Prediction
from support.cpu_capability import bf16_autocast, skip_reason
from support.eval_support import eval_model_on_synth


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    root = tmp_path_factory.mktemp("e2e")
    torch.manual_seed(0)
    Pano3D(pano3d_preset("tiny")).save_pretrained(root / "online")
    torch.manual_seed(0)
    Pano3D(pano3d_preset("tiny_all_to_all")).save_pretrained(root / "all_to_all")
    scene = generate_scene(11, frames=6, size=(64, 48))
    images = root / "images"
    images.mkdir()
    for i, image in enumerate(scene.images):
        Image.fromarray(image).save(images / f"frame_{i}.png")
    return root


def _predict(assets, model: str, out, *extra) -> None:
    argv = ["predict", str(assets / "images"), "-o", str(out), "--model", str(assets / model), "--quiet"]
    assert main([*argv, *extra]) == 0


@pytest.mark.parametrize("model, extra", [("online", ["--resolution", "64"]), ("all_to_all", [])])
def test_predict_outputs_are_consistent(assets, tmp_path, model, extra):
    out = tmp_path / "out"
    _predict(assets, model, out, *extra)
    pred = Prediction.load(out)
    n, h, w = pred.confidence.shape
    assert n == 6 and pred.frame_names == [f"frame_{i}" for i in range(6)]
    kept = pred.confidence >= pred.min_confidence
    cloud = trimesh.load(out / "points.ply", process=False)
    assert len(cloud.vertices) == int(kept.sum())
    vertex = cloud.metadata["_ply_raw"]["vertex"]["data"]
    np.testing.assert_array_equal(np.asarray(vertex["instance"]), pred.instance[kept])
    np.testing.assert_array_equal(np.asarray(vertex["semantic"]), panoptic_semantic(pred)[kept])
    np.testing.assert_allclose(np.asarray(cloud.vertices), pred.points[kept], rtol=1e-6)
    segment_ids = {s["id"] for s in json.loads((out / "segments.json").read_text())["segments"]}
    assert set(np.unique(pred.instance)) - {0} <= segment_ids  # one id space for all frames
    for i, name in enumerate(pred.frame_names):
        rgb = np.asarray(Image.open(out / "panoptic" / f"{name}.png").convert("RGB")).astype(np.int64)
        ids = rgb[..., 0] + 256 * rgb[..., 1] + 65536 * rgb[..., 2]  # COCO rgb2id
        np.testing.assert_array_equal(ids, pred.instance[i])  # panoptic id = segment id of every frame
    images_txt = (out / "colmap" / "sparse" / "0" / "images.txt").read_text().splitlines()
    assert sum(1 for line in images_txt if line and not line.startswith("#")) >= n
    assert (out / "viewer.html").stat().st_size > 10_000
    assert pred.depth is not None and pred.depth.shape == (n, h, w)
    if model == "all_to_all":  # Pi3: world points = pose @ local points, so depth = camera-frame z
        w2c = np.linalg.inv(pred.camera_poses.astype(np.float64))
        z = np.einsum("nj,nhwj->nhw", w2c[:, 2, :3], pred.points) + w2c[:, None, None, 2, 3]
        np.testing.assert_allclose(pred.depth, z, rtol=1e-3, atol=1e-4)


def test_predict_with_a_class_file_and_voxel_size(assets, tmp_path):
    classes = tmp_path / "classes.txt"
    classes.write_text("armchair\nrice cooker\nparquet\n", encoding="utf-8")
    out = tmp_path / "out"
    _predict(assets, "online", out, "--resolution", "64", "--classes", str(classes), "--voxel-size", "0.5")
    pred = Prediction.load(out)
    assert pred.class_names == ["armchair", "rice cooker", "parquet"]
    assert pred.semantic.max() < 3
    cloud = trimesh.load(out / "points.ply", process=False)
    assert 0 < len(cloud.vertices) < int((pred.confidence >= pred.min_confidence).sum())


def test_query_gives_text_dependent_relevance(assets, tmp_path):
    out = tmp_path / "out"
    _predict(assets, "online", out, "--resolution", "64")
    assert main(["query", str(out), "chair", "a wooden floor"]) == 0
    with np.load(out / "query" / "relevance.npz") as data:
        relevance = data["relevance"].astype(np.float32)
    assert relevance.shape[:2] == (2, 6)
    assert not np.allclose(relevance[0], relevance[1])
    assert "Query" in (out / "viewer.html").read_text() or "query" in (out / "viewer.html").read_text()


def test_python_api_predict_and_query(assets):
    model = Pano3D.from_pretrained(assets / "online")
    scene = generate_scene(12, frames=4, size=(64, 48))
    pred = pano3d.predict(model, list(scene.images), resolution=64)
    assert pred.num_frames == 4 and pred.points.shape == (4, 64, 64, 3)
    relevance = pred.query(["sofa", "ceiling lamp"])
    assert relevance.shape == (2, 4, 64, 64)
    assert not np.allclose(relevance[0], relevance[1])
    again = pano3d.predict(model, np.stack(scene.images), resolution=64)  # an (N, H, W, 3) array
    np.testing.assert_array_equal(pred.points, again.points)  # deterministic


def test_eval_with_model_and_demo(assets, tmp_path):
    eval_model_on_synth(assets / "online", tmp_path, "64x64")
    demo = tmp_path / "demo"
    assert main(["demo", "--model", str(assets / "online"), "-o", str(demo), "--frames", "4", "--quiet"]) == 0
    assert (demo / "metrics.json").is_file()
    assert (demo / "prediction" / "demo_0000" / "viewer.html").is_file()


def test_demo_without_embedded_model_is_a_clear_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("pano3d.model.io.available_model_names", lambda: [])
    assert main(["demo", "-o", str(tmp_path / "demo")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pano3d-synth-small" in err[0]
    assert not (tmp_path / "demo").exists()


def test_predict_stream_writes_incrementally(assets, tmp_path):
    out = tmp_path / "stream"
    _predict(assets, "online", out, "--resolution", "64", "--stream", "--keyframes", "3")
    meta = json.loads((out / "meta.json").read_text())
    assert meta["num_frames"] == 6
    cloud = trimesh.load(out / "points.ply", process=False)
    assert len(cloud.vertices) > 0
    assert len(list((out / "frames").iterdir())) == 6


def test_export_threshold_follows_the_model_recommendation(assets):
    from pano3d.inference.postprocess import PostprocessConfig
    from pano3d.inference.predictor import PredictOptions, Predictor
    from pano3d.prediction import DEFAULT_MIN_CONFIDENCE

    model = Pano3D.from_pretrained(assets / "online")
    images = list(generate_scene(12, frames=3, size=(64, 48)).images)
    frames = InputFrames(images, ["a", "b", "c"])
    default = Predictor(model, PredictOptions(resolution=64, progress=False)).predict(frames)
    assert default.min_confidence == DEFAULT_MIN_CONFIDENCE
    model.config.min_confidence = 1.0  # a folder may recommend its own threshold
    recommended = Predictor(model, PredictOptions(resolution=64, progress=False)).predict(frames)
    assert recommended.min_confidence == 1.0
    explicit = PredictOptions(
        resolution=64, progress=False, postprocess=PostprocessConfig(min_confidence=2.0)
    )
    assert Predictor(model, explicit).predict(frames).min_confidence == 2.0


@pytest.mark.parametrize("precision", ["fp32", "bf16"])  # dense weights; bf16 prepacked
def test_cpu_prediction_uses_onednn_linears_with_unchanged_outputs(assets, precision, monkeypatch):
    from pano3d.inference import runner as predictor_module
    from pano3d.inference.predictor import PredictOptions, Predictor
    from pano3d.layers import onednn_linear
    from pano3d.runtime import linear_modes
    from pano3d.runtime import precision as precision_module

    if not onednn_linear.onednn_linear_supported():
        pytest.skip("oneDNN linear unavailable")
    if precision == "bf16" and not bf16_autocast():
        pytest.skip(skip_reason("bf16 CPU autocast"))
    scene = generate_scene(13, frames=5, size=(64, 48))
    model = Pano3D.from_pretrained(assets / "online")
    options = PredictOptions(resolution=64, precision=precision, render_chunk=4)
    # fp32: whichever kernel the probe measured faster; here the oneDNN one is forced
    monkeypatch.setattr(precision_module, "choose", lambda result, candidates: "fp32+onednn")
    calls = []
    real = linear_modes.use_onednn_linears
    spy = lambda module, prepack: calls.append(prepack) or real(module, prepack)  # noqa: E731
    monkeypatch.setattr(linear_modes, "use_onednn_linears", spy)
    fast = Predictor(model, options).predict(list(scene.images))
    assert calls[-1:] == [precision == "bf16"]
    assert any(type(m) is onednn_linear.OneDNNLinear for m in model.modules())
    assert not any(onednn_linear._PREPACKED.get(m) for m in model.modules())  # freed after the call
    assert any(n.startswith(f"precision {precision}") for n in fast.notes)
    # the reference: the same compute dtype with plain nn.Linear (F.linear; MKL in fp32)
    dtype = torch.bfloat16 if precision == "bf16" else None
    plain_precision = lambda *args, **kwargs: precision_module.Precision("cpu", dtype, "mkl")  # noqa: E731
    monkeypatch.setattr(predictor_module, "resolve_run_precision", plain_precision)
    plain = Predictor(model, PredictOptions(resolution=64, render_chunk=4)).predict(list(scene.images))
    assert not any(type(m) is onednn_linear.OneDNNLinear for m in model.modules())  # plain run
    if precision == "fp32":
        np.testing.assert_allclose(fast.points, plain.points, rtol=1e-4, atol=1e-5)
        np.testing.assert_array_equal(fast.semantic, plain.semantic)
    else:
        # Prepacked oneDNN bf16 vs bf16 autocast through F.linear: bit-identical points on the AVX2
        # EPYC (max |diff| 0.0); the bound allows one bf16 rounding step (2**-8) of the largest point
        # where another CPU's kernels block the sums differently.
        scale = np.abs(plain.points).max()
        np.testing.assert_allclose(fast.points, plain.points, rtol=2**-8, atol=2**-8 * scale)
        assert (fast.semantic == plain.semantic).mean() >= 0.99  # identical on the AVX2 EPYC


def test_bf16_prediction_stays_near_fp32(assets):
    """bf16 autocast changes the network's outputs by rounding only; the points' post-processing
    (`reconcile_points`: a point whose residual to its own depth exceeds rtol is moved to that
    depth) is a step at rtol, so the few pixels whose residual sits at the step may move far.
    Measured on the AVX2 EPYC (random-weight tiny model, scene 13): 13 of 20480 pixels changed
    side (residual 0.5008 fp32 vs 0.4941 bf16 at rtol 0.5), moving up to 1.45 (14.6 % of the
    largest |coordinate|, 9.98); every other pixel within 0.166, 99th percentile 0.047 (0.47 %)."""
    from pano3d.inference import runner as predictor_module
    from pano3d.inference.predictor import PredictOptions, Predictor
    from pano3d.runtime.precision import Precision

    if not bf16_autocast():
        pytest.skip(skip_reason("bf16 CPU autocast"))
    model = Pano3D.from_pretrained(assets / "online")
    images = list(generate_scene(13, frames=5, size=(64, 48)).images)
    runs = {}
    for name, dtype in (("fp32", None), ("bf16", torch.bfloat16)):
        with pytest.MonkeyPatch.context() as patch:
            chosen = lambda *args, dtype=dtype, **kwargs: Precision("cpu", dtype, "mkl")  # noqa: E731
            patch.setattr(predictor_module, "resolve_run_precision", chosen)
            runs[name] = Predictor(model, PredictOptions(resolution=64, render_chunk=4)).predict(images)
    fp32, bf16 = runs["fp32"], runs["bf16"]
    assert any(n.startswith("precision bf16") for n in bf16.notes)
    scale = np.abs(fp32.points).max()
    error = np.linalg.norm(bf16.points - fp32.points, axis=-1)
    assert np.quantile(error, 0.99) <= 1e-2 * scale
    assert (error <= 3e-2 * scale).mean() >= 0.99
    assert (bf16.semantic == fp32.semantic).mean() >= 0.95


@pytest.mark.parametrize(
    "model, extra", [("online", ["--resolution", "64"]), ("all_to_all", ["--max-pixels", "4000"])]
)
@pytest.mark.parametrize("portrait", [False, True])
def test_every_photo_runs_whole_at_its_own_aspect_ratio(assets, tmp_path, capsys, model, extra, portrait):
    """Issue 15: 16:9 photos lost 44 % of their width to a silent centre square (online backbone)."""
    rng = np.random.default_rng(3)
    size = (72, 128) if not portrait else (128, 72)
    folder = tmp_path / "photos"
    folder.mkdir()
    photos = [rng.integers(0, 255, (*size, 3), dtype=np.uint8) for _ in range(2)]
    for i, photo in enumerate(photos):
        Image.fromarray(photo).save(folder / f"p{i}.png")
    out = tmp_path / "out"
    argv = ["predict", str(folder), "-o", str(out), "--model", str(assets / model), "--quiet", *extra]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    pred = Prediction.load(out)
    h, w = pred.images.shape[1:3]
    assert (h > w) == portrait and abs(np.log((w / h) / (size[1] / size[0]))) < 0.2
    assert f"resized whole (every pixel kept) 2 frame(s) to {w}x{h}" in printed
    whole = np.asarray(Image.fromarray(photos[0]).resize((w, h), Image.Resampling.LANCZOS))
    np.testing.assert_array_equal(pred.images[0], whole)  # the full width reaches the outputs
    assert main([*argv, "--crop"]) == 0
    assert "centre-cropped" in capsys.readouterr().out


def test_rerun_keeps_user_files_unless_overwrite_and_an_empty_cloud_is_an_error(assets, tmp_path, capsys):
    out = tmp_path / "out"
    _predict(assets, "online", out, "--resolution", "64")
    (out / "my_notes.txt").write_text("keep me")
    argv = ["predict", str(assets / "images"), "-o", str(out), "--model", str(assets / "online")]
    argv += ["--quiet", "--resolution", "64", "--no-glb", "--no-colmap"]
    assert main(argv) == 2
    assert "my_notes.txt" in capsys.readouterr().err and (out / "my_notes.txt").exists()
    assert main([*argv, "--overwrite"]) == 0 and not (out / "my_notes.txt").exists()
    assert main([*argv, "--overwrite", "--min-confidence", "1e9"]) == 2
    assert "removes every point" in capsys.readouterr().err
    assert (out / "points.ply").exists()  # the earlier output is untouched


def test_stream_a_video_gives_every_output_and_query_reads_it(assets, tmp_path, capsys):
    """Issue 15: --stream refused videos, printed nothing and wrote only points.ply and frames."""
    av = pytest.importorskip("av")
    scene = generate_scene(11, frames=6, size=(64, 48))
    video = tmp_path / "walk.mp4"
    with av.open(str(video), "w") as container:
        stream = container.add_stream("mpeg4", rate=10)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        for image in scene.images:
            container.mux(stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")))
        container.mux(stream.encode())
    out = tmp_path / "out"
    argv = ["predict", str(video), "-o", str(out), "--model", str(assets / "online"), "--stream"]
    assert main([*argv, "--resolution", "64", "--render-chunk", "4", "--keyframes", "3"]) == 0
    captured = capsys.readouterr()
    assert "stream: 100%" in captured.err and "frames/s" in captured.out and "peak RSS" in captured.out
    expected = {"points.ply", "predictions.npz", "segments.json", "panoptic.json", "viewer.html", "colmap"}
    expected |= {"scene_rgb.glb", "semantic", "instance", "panoptic", "overlay", "frames", "meta.json"}
    assert expected <= {p.name for p in out.iterdir()}
    assert len(list((out / "instance").glob("*.png"))) == len(list((out / "frames").glob("*.npz"))) == 6
    coco = json.loads((out / "panoptic.json").read_text())
    assert len(coco["images"]) == len(coco["annotations"]) == 6
    pred = Prediction.load(out)
    assert pred.has_queries and pred.num_frames == 6
    assert main(["query", str(out), "a chair"]) == 0
    assert (out / "query").is_dir()


def test_int8_prediction_is_close_to_fp32(assets):
    from pano3d.inference.predictor import PredictOptions, Predictor
    from pano3d.runtime.linear_modes import int8_supported

    if not int8_supported():
        pytest.skip("no quantized engine in this torch build")
    # generator 1: the scene this bound was measured on (generator 2 moved scene 13)
    scene = generate_scene(13, frames=5, size=(64, 48), version="pano3d-synth-1")
    model = Pano3D.from_pretrained(assets / "online")
    reference = Predictor(model, PredictOptions(resolution=64, precision="fp32")).predict(list(scene.images))
    int8 = Predictor(model, PredictOptions(resolution=64, precision="int8")).predict(list(scene.images))
    assert "precision int8 on cpu" in int8.notes
    assert not any("quantized" in type(m).__module__ for m in model.modules())  # float layers restored
    scale = np.abs(reference.points).max()
    assert 0 < np.abs(int8.points - reference.points).max() <= 0.2 * scale
