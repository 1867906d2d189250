import pytest

from pano3d.classes import BUILTIN_NAMES, load_class_set
from pano3d.errors import UserError
from pano3d.eval.instance_ap import SCANNET_INSTANCE_CLASS_IDS, SCANNET_INSTANCE_CLASS_NAMES
from pano3d.eval.semantic import SCANNET20_CLASS_IDS, SCANNET20_CLASS_NAMES


def test_scannet20_matches_the_benchmark_constants():
    cs = load_class_set("scannet20")
    assert cs.ids == SCANNET20_CLASS_IDS and cs.names == SCANNET20_CLASS_NAMES
    assert cs.thing_ids == SCANNET_INSTANCE_CLASS_IDS
    assert tuple(cs.name_of(i) for i in cs.thing_ids) == SCANNET_INSTANCE_CLASS_NAMES
    assert cs.stuff_ids == (1, 2)


def test_scannet200_splits_and_train_only_classes():
    cs = load_class_set("ScanNet200")
    assert len(cs) == 200 and len(set(cs.ids)) == 200
    assert {k: len(v) for k, v in cs.splits.items()} == {"head": 66, "common": 68, "tail": 66}
    assert set(cs.splits["head"]) | set(cs.splits["common"]) | set(cs.splits["tail"]) == set(cs.ids)
    assert sum(not v for v in cs.in_val) == 11
    assert cs.id_of("chair") == 2 and cs.name_of(1) == "wall"


def test_scannetpp_sets():
    top = load_class_set("scannetpp100")
    inst = load_class_set("scannetpp84")
    assert len(top) == 100 and top.ids == tuple(range(100))
    assert len(inst) == 84 and sum(top.thing_mask) == 84
    assert all(top.names[i] == n for i, n in zip(inst.ids, inst.names))  # ids index the top-100 list
    assert "wall" not in inst.names and "table" in inst.names


def test_nyu40_and_synth():
    nyu = load_class_set("nyu40")
    assert nyu.ids == tuple(range(1, 41)) and nyu.name_of(39) == "otherfurniture"
    synth = load_class_set("synth")
    assert synth.ids == tuple(range(len(synth))) and synth.names[0] == "wall"
    assert all(n for n in BUILTIN_NAMES)


def test_user_class_file(tmp_path):
    path = tmp_path / "mine.txt"
    path.write_text("chair\n\ntable  \nlamp\n", encoding="utf-8")
    cs = load_class_set(path)
    assert cs.names == ("chair", "table", "lamp") and cs.ids == (0, 1, 2) and all(cs.thing_mask)


@pytest.mark.parametrize(
    "content, message",
    [
        (b"", "empty"),
        (b"\n  \n", "empty"),
        (b"chair\ntable\nchair\n", "mine.txt:3: duplicate"),
        (b"chair\n\xff\xfe\n", "mine.txt:2: not valid UTF-8"),
        (b"chair\n" + b"x" * 500 + b"\n", "mine.txt:2"),
    ],
)
def test_user_class_file_errors(tmp_path, content, message):
    path = tmp_path / "mine.txt"
    path.write_bytes(content)
    with pytest.raises(UserError, match=message):
        load_class_set(path)


def test_unknown_names():
    with pytest.raises(UserError, match="unknown class set"):
        load_class_set("scannet21")
    with pytest.raises(UserError, match="not found"):
        load_class_set("missing_file.txt")
    with pytest.raises(UserError, match="not in class set"):
        load_class_set("scannet20").id_of("unicorn")
