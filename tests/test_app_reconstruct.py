"""`pano3d.app.reconstruct` without a browser: a tiny random model on 3 procedural frames."""

import json
from pathlib import Path

import pytest
import torch

from pano3d.app.config import AppConfig
from pano3d.app.models import ModelCache, model_choices
from pano3d.app.reconstruct import RunSettings, parse_class_names, reconstruct
from pano3d.app.sessions import SessionStore
from pano3d.errors import UserError
from pano3d.model import Pano3D
from pano3d.model.config import pano3d_preset
from support.app_support import write_bad_inputs, write_photos

FIXTURES = Path(__file__).parent / "fixtures"


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    torch.manual_seed(0)
    return str(Pano3D(pano3d_preset("tiny")).save_pretrained(tmp_path_factory.mktemp("tiny") / "model"))


def _run(session, files, model_dir, **settings):
    steps = []
    result = reconstruct(
        session,
        [(f, f.name) for f in files],
        RunSettings(model=model_dir, precision="fp32", resolution=64, **settings),
        AppConfig(models=[model_dir]),
        ModelCache(),
        {model_dir},
        lambda fraction, text: steps.append((fraction, text)),
    )
    return result, steps


def test_a_run_writes_the_predict_output_and_reports_progress(tmp_path, model_dir):
    photos = write_photos(tmp_path / "photos", count=3, size=(64, 48))
    store = SessionStore(root=tmp_path / "sessions")
    session = store.get("tab")
    session.queries = ["old query"]
    result, steps = _run(session, photos, model_dir, custom_classes="chair, rice cooker\nchair")
    for name in ("viewer.html", "points.ply", "predictions.npz", "segments.json", "overlay"):
        assert (session.result_dir / name).exists()
    assert result.frames == 3 and result.points > 0 and "3 frames at 64x" in result.summary()
    assert set(result.seconds) == {"decode", "predict", "export"}
    fractions = [f for f, _ in steps]
    assert fractions == sorted(fractions) and fractions[0] == 0.0 and fractions[-1] == 1.0
    assert any("predicting" in text for _, text in steps)
    classes = [c["name"] for c in json.loads((session.result_dir / "segments.json").read_text())["classes"]]
    assert classes == ["chair", "rice cooker"]
    assert session.queries == [] and session.version == 1 and session.has_result()

    # a bad upload: a message naming the user's file; the earlier result stays
    bad = tmp_path / "holiday.jpg"
    bad.write_text("not a jpeg")
    before = (session.result_dir / "predictions.npz").read_bytes()
    with pytest.raises(UserError) as info:
        _run(session, [photos[0], bad], model_dir)
    assert str(info.value).startswith("holiday.jpg: not a readable image") and str(session.folder) not in str(
        info.value
    )
    assert (session.result_dir / "predictions.npz").read_bytes() == before and session.version == 1
    store.close_all()


def test_a_video_is_sampled_and_capped(tmp_path, model_dir):
    video = write_bad_inputs(tmp_path / "inputs")["video"]  # 10 frames, 64x48
    session = SessionStore(root=tmp_path / "sessions").get("tab")
    result, _ = _run(session, [video], model_dir, every=2, max_frames=3)
    assert result.frames == 3
    names = json.loads((session.result_dir / "panoptic.json").read_text())["images"]
    assert [n["file_name"] for n in names] == ["walk_000000", "walk_000002", "walk_000004"]


def test_only_offered_models_run_and_settings_are_checked(tmp_path, model_dir):
    session = SessionStore(root=tmp_path).get("tab")
    photo = write_photos(tmp_path / "photos", count=1, size=(64, 48))
    with pytest.raises(UserError, match="not offered"):
        reconstruct(session, [(photo[0], "a.jpg")], RunSettings(model="/etc"), AppConfig(), ModelCache(),
                    {model_dir}, lambda *a: None)  # fmt: skip
    with pytest.raises(UserError, match="precision"):
        settings = RunSettings(model=model_dir, precision="fp8")
        reconstruct(session, [(photo[0], "a.jpg")], settings, AppConfig(), ModelCache(), {model_dir}, print)
    with pytest.raises(UserError, match="max frames"):
        _run(session, photo, model_dir, max_frames=1000)
    assert not session.has_result()


def test_class_names_and_model_choices(tmp_path, model_dir):
    assert parse_class_names(" chair,, lamp\nchair ,sofa ", 10) == ["chair", "lamp", "sofa"]
    with pytest.raises(UserError, match="at most 2"):
        parse_class_names("a, b, c", 2)
    with pytest.raises(UserError, match="longer than 200"):
        parse_class_names("x" * 201, 2)
    (tmp_path / "not_a_model").mkdir()
    choices = model_choices(["pano3d-synth-small"], Path(model_dir).parent)  # every folder with a config.json
    assert choices == [
        ("pano3d-synth-small (shipped Pano3D)", "pano3d-synth-small"),
        (f"{model_dir} (Pano3D)", model_dir),
    ]
    assert model_choices([model_dir], Path(model_dir).parent) == choices[1:]  # no repeats
    with pytest.raises(UserError):
        model_choices([str(tmp_path / "missing")])


def test_converted_folders_are_offered_and_a_panst3r_folder_runs_and_answers_queries(tmp_path):
    pytest.importorskip("transformers")
    pytest.importorskip("sentencepiece")
    from pano3d.app.models import describe_model
    from pano3d.app.query import run_query
    from pano3d.convert.must3r import convert_must3r
    from support.panst3r_support import convert_fixture

    must3r = convert_must3r(FIXTURES / "must3r" / "checkpoint.pth", tmp_path / "must3r")
    assert describe_model(str(must3r)) == f"{must3r} (MUSt3R backbone)"
    panst3r = str(convert_fixture(tmp_path))
    assert describe_model(panst3r) == f"{panst3r} (PanSt3R)"
    photos = write_photos(tmp_path / "photos", count=3, size=(96, 64))
    session = SessionStore(root=tmp_path / "sessions").get("tab")
    result = reconstruct(
        session,
        [(f, f.name) for f in photos],
        RunSettings(model=panst3r, precision="fp32", resolution=96, keyframes=2),
        AppConfig(models=[panst3r]),
        ModelCache(),
        {panst3r},
        lambda *a: None,
    )
    assert result.frames == 3 and (session.result_dir / "viewer.html").is_file()
    found = run_query(session, "a wooden floor")
    assert found.mode_index == 0 and (session.result_dir / "query" / found.overlay_folder).is_dir()
