"""model.trajectory.calibration: the weight temperature is fitted by the winner's NLL, tempers only the weights, and
travels in the bundle's config."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from model.trajectory.bundle import load_bundle, make_random_bundle
from model.trajectory.calibration import calibrate_bundle, fit_temperature, temper, winner_nll
from model.trajectory.synthetic import synthetic_batch
from tests.unit.trajectory.conftest import SMALL


def _categorical(n: int, m: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """True probabilities (n, m) and winners drawn from them (seeded)."""
    rng = np.random.default_rng(seed)
    p = np.exp(rng.normal(size=(n, m)))
    p /= p.sum(1, keepdims=True)
    return p, np.asarray([rng.choice(m, p=row) for row in p])


def test_the_fit_recovers_the_temperature_of_over_and_under_confident_weights():
    p, winner = _categorical(20_000, 6, seed=0)
    assert fit_temperature(p, winner) == pytest.approx(1.0, abs=0.05)  # calibrated weights are left as they are
    over = p**2 / (p**2).sum(1, keepdims=True)  # p^(1/0.5): tempering by T = 2 undoes it
    assert fit_temperature(over, winner) == pytest.approx(2.0, rel=0.05)
    under = np.sqrt(p) / np.sqrt(p).sum(1, keepdims=True)
    assert fit_temperature(under, winner) == pytest.approx(0.5, rel=0.05)


def test_the_fitted_temperature_minimises_the_winner_nll():
    p, winner = _categorical(3000, 6, seed=1)
    w = p**3 / (p**3).sum(1, keepdims=True)
    t = fit_temperature(w, winner)
    log_w = np.log(w)
    best = winner_nll(log_w, winner, 1.0 / t)
    for other in (0.8 * t, 0.95 * t, 1.05 * t, 1.25 * t, 1.0):
        assert best <= winner_nll(log_w, winner, 1.0 / other) + 1e-9


def test_temper_keeps_order_zeros_and_normalisation_and_refuses_bad_temperatures():
    prob = torch.tensor([[0.5, 0.3, 0.2, 0.0], [0.25, 0.25, 0.25, 0.25]], dtype=torch.float64)
    assert temper(prob, 1.0) is prob
    for t in (0.3, 3.0):
        out = temper(prob, t)
        assert torch.allclose(out.sum(-1), torch.ones(2, dtype=torch.float64))
        assert out[0, 3] == 0 and torch.equal(out[0].argsort(), prob[0].argsort())
        assert torch.allclose(out[1], prob[1])  # uniform weights stay uniform
    assert temper(prob, 3.0)[0, 0] < 0.5 < temper(prob, 0.3)[0, 0]  # T > 1 flattens, T < 1 sharpens
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="weight_temperature"):
            temper(prob, bad)


class _DS:
    def __init__(self, n: int) -> None:
        self.b = synthetic_batch(n, torch.Generator().manual_seed(3), SMALL)

    def __len__(self) -> int:
        return self.b.batch_size

    def get_batch(self, idx):
        return self.b.index(torch.as_tensor(np.asarray(idx)))


def test_a_calibrated_bundle_keeps_its_modes_and_tempers_its_weights(tmp_path):
    bundle = make_random_bundle(tmp_path / "b", "tiny")  # clusters: weighted modes
    ds = _DS(24)
    before = load_bundle(bundle).predict(ds.get_batch(np.arange(8)))
    summary = calibrate_bundle(bundle, ds, n=24)
    assert summary["samples"] == 24 and summary["temperature"] > 0
    assert summary["winner_nll_after"] <= summary["winner_nll_before"] + 1e-12
    predictor = load_bundle(bundle)
    t = predictor.model.cfg.inference.weight_temperature
    assert t == pytest.approx(summary["temperature"])
    after = predictor.predict(ds.get_batch(np.arange(8)))
    assert torch.equal(after.xy, before.xy) and torch.equal(after.cov, before.cov)
    expected = temper(before.prob.double(), t).float()
    assert torch.allclose(after.prob, expected, atol=1e-6)


def test_calibrate_can_set_the_sigma_spread_the_bundle_then_serves(tmp_path):
    import dataclasses

    bundle = make_random_bundle(tmp_path / "b", "tiny")
    ds = _DS(24)
    expected_model = load_bundle(bundle).model
    cfg = expected_model.cfg
    expected_model.cfg = cfg.replace(inference=dataclasses.replace(cfg.inference, sigma_spread=4.0))
    summary = calibrate_bundle(bundle, ds, n=24, sigma_spread=4.0)
    predictor = load_bundle(bundle)
    assert summary["sigma_spread"] == 4.0 and predictor.model.cfg.inference.sigma_spread == 4.0
    batch = ds.get_batch(np.arange(8))
    from model.trajectory.inference import predict_modes

    wide = predict_modes(expected_model, batch)  # the untempered modes at spread 4
    assert torch.allclose(predictor.predict(batch).xy.double(), wide.xy.double(), atol=1e-4)


def test_a_raw_sample_bundle_has_nothing_to_calibrate(tmp_path):
    bundle = make_random_bundle(tmp_path / "b", "tiny_cvae")
    with pytest.raises(ValueError, match="uniform weights"):
        calibrate_bundle(bundle, _DS(8), n=8)


def test_evaluation_scores_tempered_weights_beside_the_predictor_weights(tmp_path):
    from model.trajectory.evaluate import evaluate_predictor

    predictor = load_bundle(make_random_bundle(tmp_path / "b", "tiny"))
    ds = _DS(16)
    plain = evaluate_predictor(predictor, ds, batch_size=8)
    both = evaluate_predictor(predictor, ds, batch_size=8, weight_temperature=2.5)
    assert both["overall"] == plain["overall"]  # the predictor's own weights are scored as before
    t = both["tempered"]
    assert t["temperature"] == 2.5 and sum(t["top_mode_bins"]["count"]) == 16
    cfg = predictor.model.cfg
    predictor.model.cfg = cfg.replace(inference=dataclasses.replace(cfg.inference, weight_temperature=2.5))
    direct = evaluate_predictor(predictor, ds, batch_size=8)["overall"]  # the same weights, tempered in the model
    for k in ("brier", "winner_prob", "nll_mix_3s", "ece_top", "ece"):
        assert t[k] == pytest.approx(direct[k], rel=1e-5, abs=1e-6), k
    assert direct["minADE"] == plain["overall"]["minADE"]


class _RecordingDS(_DS):
    """A _DS that remembers which samples were asked for."""

    def __init__(self, n: int) -> None:
        super().__init__(n)
        self.asked: list[int] = []

    def get_batch(self, idx):
        self.asked += [int(i) for i in np.asarray(idx)]
        return super().get_batch(idx)


def test_the_fit_draws_its_samples_over_the_whole_split_with_its_seed():
    from model.trajectory.calibration import fit_indices

    drawn = fit_indices(1000, 50, seed=0)
    assert len(set(drawn.tolist())) == 50 and np.all(np.diff(drawn) > 0)
    assert drawn.max() > 500  # not the first recording's samples only
    np.testing.assert_array_equal(drawn, fit_indices(1000, 50, seed=0))
    assert not np.array_equal(drawn, fit_indices(1000, 50, seed=1))
    np.testing.assert_array_equal(fit_indices(1000, 50, seed=None), np.arange(50))  # a shuffled view's first n
    np.testing.assert_array_equal(fit_indices(30, 50, seed=0), np.arange(30))  # all of a small split


def test_a_bundle_is_calibrated_on_the_seeded_draw_and_says_so(tmp_path):
    bundle = make_random_bundle(tmp_path / "b", "tiny")
    ds = _RecordingDS(40)
    summary = calibrate_bundle(bundle, ds, n=10, seed=3)
    from model.trajectory.calibration import fit_indices

    assert ds.asked == fit_indices(40, 10, seed=3).tolist() and summary["sample_seed"] == 3
    assert summary["samples"] == 10
