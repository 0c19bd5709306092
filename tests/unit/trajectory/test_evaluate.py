import math

import numpy as np
import torch

from model.trajectory.baselines import ConstantVelocityPredictor
from model.trajectory.evaluate import calibration_terms, evaluate_predictor, expected_calibration_error, format_report
from model.trajectory.synthetic import synthetic_batch
from model.types import ModePrediction
from model.viz.reliability import plot_reliability

from .conftest import SMALL


class _DS:
    def __init__(self, b):
        self.b = b

    def __len__(self):
        return self.b.batch_size

    def get_batch(self, idx):
        return self.b.index(torch.as_tensor(np.asarray(idx)))


def test_constant_velocity_is_exact_on_straight_constant_speed_tracks():
    b = synthetic_batch(4, torch.Generator().manual_seed(0), SMALL)
    v = 8.0
    t = 0.1 * torch.arange(-9, 31, dtype=torch.float32)
    b.hist_xy = torch.stack([v * t[:10], torch.zeros(10)], -1).expand(4, 10, 2).clone()
    b.fut_xy = torch.stack([v * t[10:], torch.zeros(30)], -1).expand(4, 30, 2).clone()
    b.fut_yaw = torch.zeros(4, 30)
    res = evaluate_predictor(ConstantVelocityPredictor(), _DS(b))
    assert res["overall"]["minADE"] < 1e-4 and res["overall"]["miss"] == 0.0
    # NLL of a zero error under sigma(1 s) = 0.2 + 0.8 = 1 m: log(2 pi)
    assert math.isclose(res["overall"]["nll_mix_1s"], math.log(2 * math.pi), rel_tol=1e-5)
    # one mode: the weights say nothing, so the calibration metrics are n/a (None), not a trivial 1.0 or 0
    assert res["overall"]["winner_prob"] is None and res["overall"]["ece_top"] is None and res["count"] == 4
    assert res["calibration"]["weighted"] is False


def test_calibration_terms_by_hand():
    b = synthetic_batch(1, torch.Generator().manual_seed(0), SMALL)
    gt = b.fut_xy
    xy = torch.stack([gt[0] + 5.0, gt[0], gt[0] + 1.0])[None]  # mode 1 is the winner
    pred = ModePrediction(xy, torch.zeros(1, 3, 30), torch.eye(2).expand(1, 3, 30, 2, 2),
                          torch.tensor([[0.2, 0.5, 0.3]]))
    c = calibration_terms(pred, b)
    assert math.isclose(float(c["winner_prob"]), 0.5, rel_tol=1e-6)
    assert float(c["top1_is_winner"]) == 1.0
    assert math.isclose(float(c["brier"]), 0.04 + 0.25 + 0.09, rel_tol=1e-5)


def test_expected_calibration_error_by_hand():
    p = np.array([0.9, 0.9, 0.1, 0.1])
    hit = np.array([1.0, 0.0, 0.0, 0.0])
    # bin 0.9: mean p 0.9, hit rate 0.5 -> 0.4 * 0.5; bin 0.1: 0.1 vs 0 -> 0.1 * 0.5
    assert math.isclose(expected_calibration_error(p, hit), 0.25, rel_tol=1e-9)


def test_per_scenario_breakdown_counts():
    b = synthetic_batch(12, torch.Generator().manual_seed(5), SMALL)
    res = evaluate_predictor(ConstantVelocityPredictor(), _DS(b), max_samples=8)
    assert res["count"] == 8
    assert sum(v["count"] for v in res["per_scenario"].values()) == 8


class _FixedWeights:
    """Three modes around the ground truth; the closest mode gets weight `w_best` (calibration hand case)."""

    def __init__(self, w_best, uniform=False):
        self.w_best, self.uniform = w_best, uniform

    def predict(self, batch):
        gt = batch.fut_xy
        B = gt.shape[0]
        xy = torch.stack([gt + 0.1, gt + 2.0, gt - 3.0], 1)
        prob = torch.tensor([self.w_best, (1 - self.w_best) / 2, (1 - self.w_best) / 2]).expand(B, 3)
        if self.uniform:
            prob = torch.full((B, 3), 1 / 3)
        cov = torch.eye(2).expand(B, 3, gt.shape[1], 2, 2)
        return ModePrediction(xy, torch.zeros(B, 3, gt.shape[1]), cov, prob.contiguous())


def test_top_mode_calibration_and_reliability_png(tmp_path):
    b = synthetic_batch(8, torch.Generator().manual_seed(3), SMALL)
    png = tmp_path / "rel" / "row.png"
    res = evaluate_predictor(_FixedWeights(0.7), _DS(b))
    plot_reliability(res["calibration"]["top_mode_bins"], png, title="fixed", ece=res["overall"]["ece_top"])
    # the top mode (0.7) always wins: ECE(top) = |0.7 - 1| = 0.3, Brier = 0.09 + 2 * 0.15^2
    assert math.isclose(res["overall"]["ece_top"], 0.3, rel_tol=1e-6)
    assert math.isclose(res["overall"]["brier"], 0.09 + 2 * 0.0225, rel_tol=1e-5)
    assert res["overall"]["top1_is_winner"] == 1.0
    assert max(res["calibration"]["top_mode_bins"]["count"]) == 8  # one bin (0.7 sits on an edge)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    uni = evaluate_predictor(_FixedWeights(0.7, uniform=True), _DS(b))
    plot_reliability(uni["calibration"]["top_mode_bins"], tmp_path / "u.png", weighted=False)
    for k in ("brier", "ece", "ece_top", "winner_prob", "top1_is_winner"):
        assert uni["overall"][k] is None
    assert (tmp_path / "u.png").is_file() and uni["calibration"]["weighted"] is False
    assert "n/a" in format_report(uni, "uniform")


def test_cxp_rows_report_the_conditional_mixture_nll_beside_the_clusters():
    from model.expost import EMConfig, fit_gmm
    from model.trajectory.bundle import init_model
    from model.trajectory.config import get_variant
    from model.trajectory.inference import latent_pairs
    from model.trajectory.predictor import TrajectoryPredictor

    b = synthetic_batch(6, torch.Generator().manual_seed(2), SMALL)
    model = init_model(get_variant("tiny_cxp"), 0).eval()
    gmm = fit_gmm(latent_pairs(model, b, torch.Generator().manual_seed(0)).double(), EMConfig(n_components=2,
                  max_iter=3), torch.Generator().manual_seed(0))
    res = evaluate_predictor(TrajectoryPredictor(model, gmm), _DS(b))
    o = res["overall"]
    assert {"nll_mix_3s", "nll_win_3s", "nll_cxp_mix_3s", "nll_cxp_avg_3s"} <= set(o)
    assert o["nll_cxp_mix_3s"] <= o["nll_cxp_avg_3s"] + 1e-6 and math.isfinite(o["nll_cxp_mix_1s"])
    skipped = evaluate_predictor(TrajectoryPredictor(model, gmm), _DS(b), cxp_nll=False)
    assert "nll_cxp_mix_3s" not in skipped["overall"]
    assert "nll_cxp_mix_3s" not in evaluate_predictor(ConstantVelocityPredictor(), _DS(b))["overall"]
