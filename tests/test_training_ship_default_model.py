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
