"""Confidence ranking: sparsification curves, AUSE / AURG, AUROC against brute force."""

from __future__ import annotations

import numpy as np

from pano3d.eval.confidence import FRACTIONS, aggregate_confidence, auroc, average_ranks, confidence_ranking


def test_auroc_equals_the_pairwise_count_with_ties():
    rng = np.random.default_rng(0)
    scores = rng.integers(0, 5, 60).astype(float)  # many ties
    positive = rng.random(60) < 0.4
    pos, neg = scores[positive], scores[~positive]
    brute = ((pos[:, None] > neg[None]).sum() + 0.5 * (pos[:, None] == neg[None]).sum()) / (
        len(pos) * len(neg)
    )
    assert np.isclose(auroc(scores, positive), brute)
    assert np.isnan(auroc(scores, np.zeros(60, bool)))


def test_curves_are_the_means_of_what_is_kept():
    rng = np.random.default_rng(1)
    errors, confidence = rng.random(1000), rng.random(1000)
    stats = confidence_ranking(errors, confidence)
    order = np.argsort(confidence)
    for q, value, oracle in zip(FRACTIONS, stats["curve"], stats["oracle"]):
        removed = int(round(q * 1000))
        assert np.isclose(value, errors[order][removed:].mean())
        assert np.isclose(oracle, np.sort(errors)[: 1000 - removed].mean())
        assert oracle <= value + 1e-12
    assert np.isclose(stats["thresholds"][1], np.quantile(confidence, 0.1))


def test_perfect_inverted_and_random_confidence():
    rng = np.random.default_rng(2)
    errors = rng.exponential(size=5000)
    perfect = confidence_ranking(errors, -errors)
    assert np.isclose(perfect["ause"], 0.0) and np.isclose(perfect["auroc"], 1.0) and perfect["aurg"] > 0
    inverted = confidence_ranking(errors, errors)
    assert np.isclose(inverted["auroc"], 0.0) and inverted["aurg"] < 0
    random = confidence_ranking(errors, rng.random(5000))
    assert abs(random["auroc"] - 0.5) < 0.03 and abs(random["aurg"]) < 0.05 * errors.mean()
    summary = aggregate_confidence([perfect, inverted, None])
    assert summary["scenes"] == 2 and np.isclose(summary["auroc"], 0.5)
    assert len(summary["curve"]) == len(FRACTIONS)


def test_non_finite_points_are_dropped_and_large_inputs_subsampled():
    errors = np.array([np.nan, 1.0, 2.0, np.inf, *np.arange(20.0)])
    confidence = np.array([1.0, np.nan, 2.0, 3.0, *np.arange(20.0)])
    assert confidence_ranking(errors, confidence)["points"] == 21
    assert confidence_ranking(np.ones(5), np.ones(5)) is None
    big = confidence_ranking(np.arange(300_000.0), np.arange(300_000.0))
    assert big["points"] == 200_000


def test_average_ranks_equal_scipy_rankdata():
    from scipy.stats import rankdata

    rng = np.random.default_rng(3)
    for values in (rng.integers(0, 5, 200).astype(float), rng.normal(size=50), np.zeros(7), np.array([2.0])):
        np.testing.assert_array_equal(average_ranks(values), rankdata(values))
