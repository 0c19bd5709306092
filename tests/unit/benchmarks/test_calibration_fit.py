"""benchmarks.calibration_fit: its scores equal the metrics' own, and it recovers a known temperature."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from benchmarks.calibration_fit import analyse, scores
from model.metrics import mode_winner, top_mode_terms


def _overconfident(n: int, m: int, true_t: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Weights prob = p^(true_t) renormalised, winners drawn from p: tempering by true_t calibrates them."""
    rng = np.random.default_rng(seed)
    p = rng.dirichlet(np.full(m, 0.7), size=n)
    winner = np.array([rng.choice(m, p=row) for row in p])
    prob = p**true_t
    return prob / prob.sum(1, keepdims=True), winner


def test_scores_at_t1_are_the_metrics_top_mode_terms():
    gen = torch.Generator().manual_seed(3)
    pred, gt = torch.randn(5, 4, 6, 2, generator=gen), torch.randn(5, 6, 2, generator=gen)
    prob = torch.rand(5, 4, generator=gen) + 0.1
    terms = top_mode_terms(pred, prob, gt)
    winner = mode_winner(pred, gt).numpy()
    s = scores(prob.double().numpy(), winner, 1.0)
    np.testing.assert_allclose(s["top_prob"], terms["top_prob"].double().numpy(), rtol=1e-6)
    np.testing.assert_array_equal(s["top_hit"], terms["top_hit"].numpy())
    np.testing.assert_allclose(s["brier"], terms["brier"].double().numpy(), rtol=1e-5)


def test_the_fit_on_all_selection_samples_recovers_the_temperature_and_calibrates_held_out_samples():
    sel = _overconfident(4000, 6, true_t=2.0, seed=0)
    val = _overconfident(3000, 6, true_t=2.0, seed=1)
    out = analyse(sel, val, fit_samples=[200, 0], resamples=50, seed=0)
    assert out["selection_samples"] == 4000 and out["heldout_samples"] == 3000
    assert set(out["fits"]) == {"paper_weights", "200", "all"}
    assert out["fits"]["all"]["temperature"] == pytest.approx(2.0, rel=0.1)
    assert out["heldout_oracle"]["temperature"] == pytest.approx(2.0, rel=0.1)
    assert out["fits"]["all"]["ece_top"] < out["fits"]["paper_weights"]["ece_top"] / 2
    lo, hi = out["fits"]["all"]["ece_ci95"]
    assert lo <= out["fits"]["all"]["ece_top"] <= hi
    (spread,) = out["fit_spread"]  # only the subset fit has a spread
    assert spread["n"] == 200 and spread["t_q025"] < 2.0 < spread["t_q975"]
    assert out["fits"]["200"]["fit_samples"] == 200 and out["fits"]["all"]["fit_samples"] == 4000


def test_a_fit_size_beyond_the_selection_split_means_all_of_it():
    sel, val = _overconfident(300, 3, 1.5, 2), _overconfident(300, 3, 1.5, 3)
    out = analyse(sel, val, fit_samples=[10_000], resamples=10, seed=0)
    assert set(out["fits"]) == {"paper_weights", "all"} and out["fit_spread"] == []


def test_a_temperature_per_motion_regime_calibrates_where_one_cannot():
    from benchmarks.calibration_fit import by_motion

    def split(n_move: int, n_stand: int, seed: int):
        rng = np.random.default_rng(seed)
        move_prob, move_winner = _overconfident(n_move, 6, true_t=1.0, seed=seed)  # calibrated as they are
        stand_prob = rng.dirichlet(np.full(6, 0.7), size=n_stand) ** 2  # confident weights ...
        stand_prob /= stand_prob.sum(1, keepdims=True)
        stand_winner = rng.integers(0, 6, n_stand)  # ... but any standing mode may be the closest
        prob, winner = np.concatenate([move_prob, stand_prob]), np.concatenate([move_winner, stand_winner])
        return (prob, winner), np.r_[np.zeros(n_move, bool), np.ones(n_stand, bool)]

    sel, sel_standing = split(3000, 1000, 0)
    val, val_standing = split(3000, 1000, 1)
    out = by_motion(sel, val, sel_standing, val_standing, resamples=20, seed=0)
    assert out["standing_share"] == {"selection": 0.25, "heldout": 0.25}
    two, one = out["two_temperatures"], out["one_temperature"]
    assert two["t_standing"] > 10 and two["t_moving"] == pytest.approx(1.0, rel=0.15)
    assert two["standing"] < 0.05 < out["paper_weights"]["standing"]
    assert two["all"] < one["all"] and two["all"] < out["paper_weights"]["all"]
