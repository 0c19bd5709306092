"""Evaluate any predictor (a bundle's TrajectoryPredictor or the constant-velocity baseline) on a dataset.

Per sample: minADE_M, minFDE_M, the INTERPRET miss rate, mixture-NLL and winner-NLL at 1 s, 2 s, 3 s
(model.metrics.trajectory_metrics; winner = the min-ADE mode), on the prior path. Reported as the mean over
samples, overall and per scenario. Mode-weight calibration (the planner needs probabilities; model.metrics): with the
winner (min-ADE mode) as the "correct" mode, the mean probability given to the winner, the top-1 accuracy (the most
likely mode is the winner), the multi-class Brier score, the all-modes ECE ("ece": every (p_m, 1[m wins]) pair) and
the top-mode ECE ("ece_top": the top mode's probability against its hit rate), over 10 probability bins. A row whose
weights are uniform on every sample (raw samples, M = 1 baselines) gets None ("n/a") for these: its ECE would be 0 by
construction. `result["calibration"]` holds the reliability bins (model.viz.reliability draws them).
CXP models (a predictor with `cxp_components`): beside the clusters' NLL, the NLL of the conditional mixture itself
as the paper reports it (conditional weights and component-mean sigma trajectories, inference.cxp_component_modes):
nll_cxp_mix_{1,2,3}s = -log sum_c w_c N(gt; mean_c, diag std_c^2) and nll_cxp_avg_{1,2,3}s = sum_c w_c NLL_c (the
authors' weighted average). It decodes C (2D+1) trajectories per sample (3,250 for the paper's CXP); `cxp_nll=False`
skips it.
Ground-truth yaw and speed for the miss threshold: at the last VALID future step (model.metrics.last_valid_state).
"""

from __future__ import annotations

import math
import time
from typing import Any, Protocol

import numpy as np
import torch

from model.data.batch import TrajectoryBatch
from model.metrics import (
    NLL_STEPS,
    calibration_bins,
    last_valid_state,
    mixture_nll,
    mixture_nll_weighted_average,
    mode_winner,
    top_mode_ece,
    top_mode_terms,
    trajectory_metrics,
)
from model.trajectory.calibration import tempered
from model.types import ModePrediction


class Predictor(Protocol):
    def predict(self, batch: TrajectoryBatch) -> ModePrediction: ...


class Dataset(Protocol):
    def __len__(self) -> int: ...

    def get_batch(self, indices: np.ndarray) -> TrajectoryBatch: ...


def eval_indices(n_total: int, max_samples: int | None, seed: int = 0) -> np.ndarray:
    """All indices or a fixed seeded subset (sorted), so every model sees the same samples."""
    if not max_samples or max_samples >= n_total:
        return np.arange(n_total)
    return np.sort(np.random.default_rng(seed).choice(n_total, size=max_samples, replace=False))


CALIBRATION_KEYS = ("winner_prob", "top1_is_winner", "brier", "ece", "ece_top")


def calibration_terms(pred: ModePrediction, batch: TrajectoryBatch) -> dict[str, torch.Tensor]:
    """Per-sample winner probability, top-1 hit, Brier score, top-mode probability and the uniform flag; plus the
    (p, hit) pairs of every mode for the all-modes ECE (keys starting with "_" are not averaged)."""
    xy, gt, mask = pred.xy.double(), batch.fut_xy.double(), batch.fut_mask
    winner = mode_winner(xy, gt, mask)  # (B,)
    top = top_mode_terms(xy, pred.prob.double(), gt, mask)
    prob = pred.prob.double() / pred.prob.double().sum(-1, keepdim=True)
    onehot = torch.nn.functional.one_hot(winner, prob.shape[1]).to(prob.dtype)
    return {
        "winner_prob": prob.gather(1, winner[:, None])[:, 0],
        "top1_is_winner": top["top_hit"],
        "brier": top["brier"],
        "_top_prob": top["top_prob"],
        "_uniform": top["uniform"],
        "_p": prob.flatten(),
        "_hit": onehot.flatten(),
    }


def expected_calibration_error(p: np.ndarray, hit: np.ndarray, bins: int = 10) -> float:
    """Sum over probability bins of (bin share) * |mean p - hit rate|."""
    if p.size == 0:
        return math.nan
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.clip(np.digitize(p, edges[1:-1]), 0, bins - 1)
    ece = 0.0
    for b in range(bins):
        sel = which == b
        if sel.any():
            ece += sel.mean() * abs(p[sel].mean() - hit[sel].mean())
    return float(ece)


def _per_sample(pred: ModePrediction, batch: TrajectoryBatch, dt_s: float) -> dict[str, torch.Tensor]:
    gt = batch.fut_xy
    yaw_last, speed_last = last_valid_state(gt, batch.fut_yaw, batch.fut_mask, dt_s)
    out = trajectory_metrics(
        pred.xy.float(), pred.cov.float(), pred.prob.float(), gt, yaw_last, speed_last, batch.fut_mask
    )
    out.update(calibration_terms(pred, batch))
    return out


def cxp_mixture_nll(components: ModePrediction, batch: TrajectoryBatch) -> dict[str, torch.Tensor]:
    """Per-sample (B,) NLL of the CXP conditional mixture at 1/2/3 s: true mixture and the authors' average."""
    xy, cov, prob, gt = components.xy.float(), components.cov.float(), components.prob.float(), batch.fut_xy
    out = {}
    for name, idx in NLL_STEPS.items():
        if idx < xy.shape[2]:
            out[f"nll_cxp_mix_{name}"] = mixture_nll(xy, cov, prob, gt, idx)
            out[f"nll_cxp_avg_{name}"] = mixture_nll_weighted_average(xy, cov, prob, gt, idx)
    return out


def evaluate_predictor(
    predictor: Predictor,
    ds: Dataset,
    *,
    max_samples: int | None = None,
    batch_size: int = 128,
    seed: int = 0,
    dt_s: float = 0.1,
    progress: bool = False,
    scenarios: np.ndarray | None = None,
    cxp_nll: bool = True,
    keep_per_sample: bool = False,
    weight_temperature: float | None = None,
) -> dict[str, Any]:
    """Metrics overall and per scenario (means over samples) plus calibration and timing.

    weight_temperature: also score the predictor's weights tempered by T (model.trajectory.calibration; the modes
    are the same, so only the weight-dependent metrics change): `result["tempered"]` holds T, the overall means,
    ECEs and the reliability bins under those weights.

    `result["calibration"]["top_mode_bins"]` is what model.viz.reliability.plot_reliability draws.
    keep_per_sample: also return `result["per_sample"]`, every per-sample column as a numpy array in the order of
    `result["indices"]` (for paired bootstrap intervals between predictors scored on the same samples).
    """
    idx = eval_indices(len(ds), max_samples, seed)
    t0 = time.perf_counter()
    columns, names = _score_batches(predictor, ds, idx, batch_size, dt_s, progress, scenarios, cxp_nll,
                                    weight_temperature)
    wall = time.perf_counter() - t0
    data = {k: np.concatenate(v) for k, v in columns.items()}
    tempered_data = {k[len(TEMPERED):]: data.pop(k) for k in list(data) if k.startswith(TEMPERED)}
    p, hit = data.pop("_p", np.zeros(0)), data.pop("_hit", np.zeros(0))
    top_p, uniform = data.pop("_top_prob", np.zeros(0)), data.pop("_uniform", np.zeros(0))
    top_hit = data["top1_is_winner"] if "top1_is_winner" in data else np.zeros(0)
    weighted = not bool(np.all(uniform > 0.5))  # the row's weights carry information on some sample
    overall, per_scenario = _summaries(data, np.asarray(names), (p, hit), (top_p, top_hit), weighted)
    calibration = {"weighted": weighted, "hit": "the top mode is the min-ADE mode",
                   "top_mode_bins": calibration_bins(top_p, top_hit),
                   "uniform_share": float(np.mean(uniform)) if uniform.size else None}
    result = {
        "count": int(len(idx)),
        "overall": overall,
        "per_scenario": per_scenario,
        "calibration": calibration,
        "predict_s": wall,
        "samples_per_s": len(idx) / wall if wall > 0 else math.nan,
    }
    if weight_temperature is not None:
        result["tempered"] = _tempered_summary(tempered_data, weight_temperature)
    if keep_per_sample:
        result["per_sample"] = {**data, "top_prob": top_p}
        result["indices"] = idx
    return result


def _score_batches(predictor: Predictor, ds: Dataset, idx: np.ndarray, batch_size: int, dt_s: float, progress: bool,
                   scenarios: np.ndarray | None, cxp_nll: bool, weight_temperature: float | None
                   ) -> tuple[dict[str, list[np.ndarray]], list[str]]:
    """Predict the samples `idx` in batches: every per-sample column (float64, per batch) and each sample's scenario."""
    columns: dict[str, list[np.ndarray]] = {}
    names: list[str] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(idx), desc="evaluate", unit="sample", leave=False)
    for start in range(0, len(idx), batch_size):
        rows = idx[start : start + batch_size]
        batch = ds.get_batch(rows)
        pred = predictor.predict(batch)
        terms = _per_sample(pred.to("cpu"), batch, dt_s)
        if weight_temperature is not None:
            terms.update({f"{TEMPERED}{k}": v for k, v in _per_sample(
                tempered(pred.to("cpu"), weight_temperature), batch, dt_s).items() if k in TEMPERED_KEYS})
        comps = predictor.cxp_components(batch) if cxp_nll and hasattr(predictor, "cxp_components") else None
        if comps is not None:
            terms.update(cxp_mixture_nll(comps.to("cpu"), batch))
        for k, v in terms.items():
            columns.setdefault(k, []).append(v.detach().cpu().double().numpy())
        if scenarios is not None:
            names += [str(s) for s in scenarios[rows]]
        else:
            names += [str(s) for s in batch.meta.get("scenario", ["all"] * batch.batch_size)]
        if bar is not None:
            bar.update(len(rows))
    if bar is not None:
        bar.close()
    return columns, names


def _summaries(data: dict[str, np.ndarray], names: np.ndarray, all_modes: tuple[np.ndarray, np.ndarray],
               top_mode: tuple[np.ndarray, np.ndarray], weighted: bool) -> tuple[dict[str, Any], dict[str, Any]]:
    """Means overall and per scenario, with the ECEs of every mode's and of the top mode's (probability, hit); the
    weight-dependent ones None for a uniform-weight row."""
    (p, hit), (top_p, top_hit) = all_modes, top_mode
    overall: dict[str, Any] = {k: float(np.mean(v)) for k, v in data.items()}
    overall["ece"] = expected_calibration_error(p, hit)
    overall["ece_top"] = top_mode_ece(top_p, top_hit)
    per_scenario = {}
    for sc in sorted(set(names.tolist())):
        sel = names == sc
        vals: dict[str, Any] = {k: float(np.mean(v[sel])) for k, v in data.items()}
        vals["ece_top"] = top_mode_ece(top_p[sel], top_hit[sel])
        per_scenario[sc] = {"count": int(sel.sum()), **vals}
    if not weighted:
        for scope in (overall, *per_scenario.values()):
            scope.update({k: None for k in CALIBRATION_KEYS if k in scope})
    return overall, per_scenario


def _tempered_summary(data: dict[str, np.ndarray], temperature: float) -> dict[str, Any]:
    """The weight-dependent metrics under tempered weights (the `tempered` entry of evaluate_predictor)."""
    top_p, top_hit = data.pop("_top_prob"), data["top1_is_winner"]
    out: dict[str, Any] = {"temperature": float(temperature)}
    out.update({k: float(np.mean(v)) for k, v in data.items() if not k.startswith("_")})
    out["ece"] = expected_calibration_error(data["_p"], data["_hit"])
    out["ece_top"] = top_mode_ece(top_p, top_hit)
    out["top_mode_bins"] = calibration_bins(top_p, top_hit)
    return out


# the per-sample columns that depend on the weights (scored again under tempered weights)
TEMPERED = "tempered:"
TEMPERED_KEYS = ("nll_mix_1s", "nll_mix_2s", "nll_mix_3s", "winner_prob", "top1_is_winner", "brier", "_top_prob", "_p",
                 "_hit")


METRIC_ORDER = ("minADE", "minFDE", "miss", "nll_mix_1s", "nll_mix_2s", "nll_mix_3s", "nll_win_1s", "nll_win_2s",
                "nll_win_3s", "nll_cxp_mix_1s", "nll_cxp_mix_2s", "nll_cxp_mix_3s", "nll_cxp_avg_1s",
                "nll_cxp_avg_2s", "nll_cxp_avg_3s", "winner_prob", "top1_is_winner",
                "brier", "ece", "ece_top")


def _cell(v: Any) -> str:
    return f"{'n/a':>14}" if v is None else f"{v:>14.4f}"


def format_report(result: dict[str, Any], title: str) -> str:
    """A plain-text table: overall, then one line per scenario."""
    keys = [k for k in METRIC_ORDER if k in result["overall"]]
    head = f"{'scope':<28}{'n':>7}" + "".join(f"{k[:13]:>14}" for k in keys)
    lines = [title, head]
    lines.append(f"{'overall':<28}{result['count']:>7}" + "".join(_cell(result["overall"][k]) for k in keys))
    for sc, vals in result["per_scenario"].items():
        lines.append(f"{sc[:27]:<28}{vals['count']:>7}" + "".join(_cell(vals.get(k, math.nan)) for k in keys))
    return "\n".join(lines)
