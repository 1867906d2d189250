import json
import shutil

import numpy as np
import pytest

from pano3d.cli.main import main

CASES = [f"case{i}" for i in range(1, 7)]


def _same(value, expected, tol=1e-9):
    if expected is None:
        return value is None
    return value is not None and abs(value - expected) <= tol


@pytest.fixture(scope="module")
def fixture_copy(tmp_path_factory):
    """The ScanNet fixtures (read in place) plus an `all/` folder merging the six cases, as in the README
    (built from symbolic links: the readers only read)."""
    from conftest import FIXTURES

    root = FIXTURES / "scannet_eval"
    merged = tmp_path_factory.mktemp("eval") / "all"
    for variant in ("instance", "instance_agnostic", "semantic"):
        for case in CASES:
            source = root / "cases" / case / variant
            for path in source.rglob("*.txt"):
                target = merged / variant / path.relative_to(source)
                target.parent.mkdir(parents=True, exist_ok=True)
                target.symlink_to(path)
    return root, merged


def _check_instance(out, expected):
    assert _same(out["all_ap"], expected["all_ap"])
    assert _same(out["all_ap_50"], expected["all_ap_50"])
    assert _same(out["all_ap_25"], expected["all_ap_25"])
    for name, block in expected["classes"].items():
        for key in ("ap", "ap50", "ap25"):
            assert _same(out["classes"][name][key], block[key]), (name, key)


def _run(args, capsys):
    code = main(args)
    return code, capsys.readouterr()


@pytest.mark.parametrize("case", CASES + ["aggregate"])
def test_drop_in_round_trip_matches_official_numbers(fixture_copy, case, tmp_path, capsys):
    fixture_copy, merged = fixture_copy
    folder = merged if case == "aggregate" else fixture_copy / "cases" / case
    expected_dir = fixture_copy / ("aggregate" if case == "aggregate" else f"cases/{case}")
    expected = json.loads((expected_dir / "expected.json").read_text())
    out_file = tmp_path / "inst.json"
    code, _ = _run(["eval", "scannet-instance", "--gt", str(folder / "instance/gt"),
                    "--pred", str(folder / "instance/pred"), "-o", str(out_file)], capsys)  # fmt: skip
    assert code == 0
    _check_instance(json.loads(out_file.read_text())["instance"], expected["instance"])

    agn = expected["instance_class_agnostic"]
    for variant, extra in (("instance", ["--class-agnostic"]), ("instance_agnostic", [])):
        args = [
            "--gt",
            str(folder / variant / "gt"),
            "--pred",
            str(folder / variant / "pred"),
            "-o",
            str(out_file),
        ]
        code, _ = _run(["eval", "scannet-instance", *args, *extra], capsys)
        assert code == 0
        out = json.loads(out_file.read_text())["instance"]
        if extra:
            assert _same(out["all_ap"], agn["ap"]) and _same(out["all_ap_50"], agn["ap50"])
            assert _same(out["all_ap_25"], agn["ap25"])
        else:
            cabinet = out["classes"]["cabinet"]
            assert _same(cabinet["ap"], agn["ap"]) and _same(cabinet["ap25"], agn["ap25"])

    sem_file = tmp_path / "sem.json"
    code, captured = _run(["eval", "scannet-semantic", "--gt", str(folder / "semantic/gt"),
                           "--pred", str(folder / "semantic/pred"), "-o", str(sem_file)], capsys)  # fmt: skip
    assert code == 0
    out = json.loads(sem_file.read_text())["semantic"]
    sem = expected["semantic"]
    assert _same(out["miou"], sem["miou"], 1e-12) and _same(out["macc"], sem["macc"], 1e-12)
    for name, block in sem["classes"].items():
        assert _same(out["classes"][name]["iou"], block["iou"], 1e-12)
        assert _same(out["classes"][name]["acc"], block["acc"], 1e-12)
    assert "mIoU" in captured.out and "mAcc" in captured.out


def test_printed_table_matches_official_stdout(fixture_copy, capsys):
    folder = fixture_copy[0] / "cases" / "case1"
    code, captured = _run(["eval", "scannet-instance", "--gt", str(folder / "instance/gt"),
                           "--pred", str(folder / "instance/pred")], capsys)  # fmt: skip
    assert code == 0
    official = (folder / "official_outputs" / "instance_official_stdout.txt").read_text().splitlines()
    table = [line for line in official if ":" in line and "scans" not in line]
    ours = [line for line in captured.out.splitlines() if ":" in line]
    assert [line.split() for line in ours] == [line.split() for line in table]
    code, captured = _run(["eval", "scannet-semantic", "--gt", str(folder / "semantic/gt"),
                           "--pred", str(folder / "semantic/pred")], capsys)  # fmt: skip
    official = (folder / "official_outputs" / "semantic_official_stdout.txt").read_text().splitlines()
    rows = [line for line in official if "(" in line and ":" in line]
    assert all(row in captured.out for row in rows)


def _error(args, capsys):
    code, captured = _run(args, capsys)
    assert code == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1
    return lines[0]


@pytest.fixture
def case1_copy(fixtures_dir, tmp_path):
    """A writable copy of case1 only, for tests that break files."""
    shutil.copytree(fixtures_dir / "scannet_eval" / "cases" / "case1", tmp_path / "cases" / "case1")
    shutil.copytree(fixtures_dir / "scannet_eval" / "cases" / "case2", tmp_path / "cases" / "case2")
    return tmp_path


def test_bad_input_names_file_and_line(case1_copy, capsys):
    fixture_copy = case1_copy
    folder = fixture_copy / "cases" / "case1" / "instance"
    pred_list = folder / "pred" / "scene9001_00.txt"
    lines = pred_list.read_text().splitlines()
    pred_list.write_text("\n".join(lines[:2] + ["pred_mask/x.txt 5"] + lines[2:]) + "\n")
    message = _error(
        ["eval", "scannet-instance", "--gt", str(folder / "gt"), "--pred", str(folder / "pred")], capsys
    )
    assert "scene9001_00.txt:3" in message
    pred_list.write_text("\n".join(lines) + "\n")

    mask = folder / "pred" / "pred_mask" / "scene9001_00_000.txt"
    mask.write_text("\n".join(mask.read_text().splitlines()[:-5]) + "\n")
    message = _error(
        ["eval", "scannet-instance", "--gt", str(folder / "gt"), "--pred", str(folder / "pred")], capsys
    )
    assert "scene9001_00_000.txt" in message and "vertices" in message

    gt_file = fixture_copy / "cases" / "case1" / "semantic" / "gt" / "scene9001_00.txt"
    values = gt_file.read_text().splitlines()
    values[6] = "abc"
    gt_file.write_text("\n".join(values) + "\n")
    sem = fixture_copy / "cases" / "case1" / "semantic"
    message = _error(
        ["eval", "scannet-semantic", "--gt", str(sem / "gt"), "--pred", str(sem / "pred")], capsys
    )
    assert "scene9001_00.txt:7" in message

    message = _error(
        ["eval", "scannet-semantic", "--gt", str(sem / "nope"), "--pred", str(sem / "pred")], capsys
    )
    assert "nope" in message
    (sem / "pred" / "extra_scene.txt").write_text("1\n")
    message = _error(
        ["eval", "scannet-semantic", "--gt", str(sem / "pred"), "--pred", str(sem / "gt")], capsys
    )
    assert "does not match any GT file" in message or "abc" in message or ":" in message


def test_mask_path_outside_prediction_folder_is_rejected(case1_copy, capsys):
    folder = case1_copy / "cases" / "case2" / "instance"
    pred_list = folder / "pred" / "scene9002_00.txt"
    pred_list.write_text("../../gt/scene9002_00.txt 5 0.5\n")
    message = _error(
        ["eval", "scannet-instance", "--gt", str(folder / "gt"), "--pred", str(folder / "pred")], capsys
    )
    assert "outside" in message


def test_nan_is_written_as_null(fixture_copy, tmp_path, capsys):
    folder = fixture_copy[0] / "cases" / "case1" / "instance"
    out_file = tmp_path / "x.json"
    main(
        [
            "eval",
            "scannet-instance",
            "--gt",
            str(folder / "gt"),
            "--pred",
            str(folder / "pred"),
            "-o",
            str(out_file),
        ]
    )
    text = out_file.read_text()
    assert "NaN" not in text and json.loads(text)["instance"]["classes"]["bed"]["ap"] is None


def test_scannet200_drop_in_with_classes_option(tmp_path, capsys):
    gt_dir, pred_dir = tmp_path / "gt", tmp_path / "pred"
    (pred_dir / "pred_mask").mkdir(parents=True)
    gt_dir.mkdir()
    gt = np.zeros(600, np.int64)
    gt[:200] = 2 * 1000 + 1  # ScanNet200 id 2 = chair
    gt[200:450] = 1191 * 1000 + 2  # the largest ScanNet200 id
    gt[450:] = 1 * 1000  # wall: not an instance class
    np.savetxt(gt_dir / "scene0.txt", gt, fmt="%d")
    lines = []
    for k, (label, ids) in enumerate(((2, 2001), (1191, 1191002))):
        np.savetxt(pred_dir / "pred_mask" / f"scene0_{k}.txt", (gt == ids).astype(int), fmt="%d")
        lines.append(f"pred_mask/scene0_{k}.txt {label} 0.9")
    (pred_dir / "scene0.txt").write_text("\n".join(lines) + "\n")
    out = tmp_path / "o.json"
    args = ["--gt", str(gt_dir), "--pred", str(pred_dir), "--classes", "scannet200", "-o", str(out)]
    assert main(["eval", "scannet-instance", *args]) == 0
    result = json.loads(out.read_text())["instance"]
    assert len(result["classes"]) == 198 and abs(result["all_ap"] - 1.0) < 1e-12
    assert result["classes"]["chair"]["ap"] is not None and result["classes"]["table"]["ap"] is None
    np.savetxt(gt_dir / "scene0.txt", gt // 1000, fmt="%d")  # semantic GT: one class id per vertex
    np.savetxt(pred_dir / "scene0.txt", gt // 1000, fmt="%d")  # perfect semantic prediction
    assert main(["eval", "scannet-semantic", *args]) == 0
    semantic = json.loads(out.read_text())["semantic"]
    assert semantic["miou"] == 1.0 and len(semantic["classes"]) == 200
    capsys.readouterr()
