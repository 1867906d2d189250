"""training/ship_default_model.py: the recommended min_confidence comes from a held-out IGGT report."""

from pathlib import Path

import pytest

from support.train_support import load_training_script

SCRIPT = Path(__file__).parents[1] / "training" / "ship_default_model.py"


@pytest.fixture(scope="module")
def ship():
    return load_training_script("ship_default_model")


def _report(auroc: float) -> dict:
    fractions = [i / 10 for i in range(10)]
    thresholds = [1.0 + f for f in fractions]
    return {
        "aggregate": {
            "iggt": {"confidence": {"auroc": auroc, "fractions": fractions, "thresholds": thresholds}}
        }
    }


def test_a_ranking_confidence_drops_the_requested_fraction(ship):
    threshold, why = ship.recommended_min_confidence(_report(0.8), drop=0.2, min_auroc=0.55)
    assert threshold == pytest.approx(1.2) and "20%" in why


def test_a_confidence_that_ranks_nothing_keeps_every_point(ship):
    threshold, why = ship.recommended_min_confidence(_report(0.503), drop=0.1, min_auroc=0.55)
    assert threshold == 1.0 and "does not rank" in why


def test_both_recipes_name_their_training_commands(ship):
    assert set(ship.RECIPES) == {"v1", "v2"}
    for recipe in ship.RECIPES.values():
        for step in recipe["steps"]:
            assert step.startswith(("pano3d train configs/", "python training/"))
            named = next(word for word in step.split() if word.endswith((".yaml", ".py")))
            assert (SCRIPT.parents[1] / named).is_file()


def test_an_uncommitted_tree_is_refused_before_anything_is_written(ship, tmp_path, monkeypatch):
    import subprocess

    root = tmp_path / "repo"
    root.mkdir()
    who = ["-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run(["git", "init", "-q"], cwd=root, check=True)
    subprocess.run(["git", *who, "commit", "-q", "--allow-empty", "-m", "x"], cwd=root, check=True)
    (root / "changed.py").write_text("x = 1\n")  # untracked: the tree is not committed code
    monkeypatch.setattr(ship, "ROOT", root)
    monkeypatch.setattr("sys.argv", ["ship", str(tmp_path / "model"), "--recipe", "v2"])
    with pytest.raises(SystemExit, match="uncommitted"):
        ship.main()
    assert not (root / "src").exists() and not (root / "training").exists()
