"""Evaluate any predictor (a bundle's TrajectoryPredictor or the constant-velocity baseline) on a dataset.

Per sample: minADE_M, minFDE_M, the INTERPRET miss rate, mixture-NLL and winner-NLL at 1 s, 2 s, 3 s
(model.metrics.trajectory_metrics; winner = the min-ADE mode), on the prior path. Reported as the mean over
samples, overall and per scenario. Mode-weight calibration (the planner needs probabilities): with the
winner as the "correct" mode, the mean probability given to the winner, the top-1 accuracy (the most likely mode is
the winner), the multi-class Brier score and the expected calibration error over 10 probability bins.
Ground-truth yaw and speed for the miss threshold: at the last VALID future step (model.metrics.last_valid_state).
"""

from __future__ import annotations

import math
import time
from typing import Any, Protocol

import numpy as np
import torch

from model.data.batch import TrajectoryBatch
from model.metrics import ade, last_valid_state, trajectory_metrics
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


def calibration_terms(pred: ModePrediction, batch: TrajectoryBatch) -> dict[str, torch.Tensor]:
    """Per-sample winner probability, top-1 hit and Brier score; plus (p, hit) pairs for the ECE."""
    winner = ade(pred.xy, batch.fut_xy, batch.fut_mask).argmin(-1)  # (B,)
    prob = pred.prob / pred.prob.sum(-1, keepdim=True)
    onehot = torch.nn.functional.one_hot(winner, prob.shape[1]).to(prob.dtype)
    return {
        "winner_prob": prob.gather(1, winner[:, None])[:, 0],
        "top1_is_winner": (prob.argmax(-1) == winner).to(prob.dtype),
        "brier": ((prob - onehot) ** 2).sum(-1),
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
) -> dict[str, Any]:
    """Metrics overall and per scenario (means over samples) plus calibration and timing."""
    idx = eval_indices(len(ds), max_samples, seed)
    columns: dict[str, list[np.ndarray]] = {}
    names: list[str] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(idx), desc="evaluate", unit="sample", leave=False)
    t0 = time.perf_counter()
    for start in range(0, len(idx), batch_size):
        rows = idx[start : start + batch_size]
        batch = ds.get_batch(rows)
        pred = predictor.predict(batch)
        for k, v in _per_sample(pred.to("cpu"), batch, dt_s).items():
            columns.setdefault(k, []).append(v.detach().cpu().double().numpy())
        if scenarios is not None:
            names += [str(s) for s in scenarios[rows]]
        else:
            names += [str(s) for s in batch.meta.get("scenario", ["all"] * batch.batch_size)]
        if bar is not None:
            bar.update(len(rows))
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t0
    data = {k: np.concatenate(v) for k, v in columns.items()}
    p, hit = data.pop("_p", np.zeros(0)), data.pop("_hit", np.zeros(0))
    names_arr = np.asarray(names)
    overall = {k: float(np.mean(v)) for k, v in data.items()}
    overall["ece"] = expected_calibration_error(p, hit)
    per_scenario = {}
    for sc in sorted(set(names)):
        sel = names_arr == sc
        per_scenario[sc] = {"count": int(sel.sum()), **{k: float(np.mean(v[sel])) for k, v in data.items()}}
    return {
        "count": int(len(idx)),
        "overall": overall,
        "per_scenario": per_scenario,
        "predict_s": wall,
        "samples_per_s": len(idx) / wall if wall > 0 else math.nan,
    }


METRIC_ORDER = ("minADE", "minFDE", "miss", "nll_mix_1s", "nll_mix_2s", "nll_mix_3s", "nll_win_1s", "nll_win_2s",
                "nll_win_3s", "winner_prob", "top1_is_winner", "brier", "ece")


def format_report(result: dict[str, Any], title: str) -> str:
    """A plain-text table: overall, then one line per scenario."""
    keys = [k for k in METRIC_ORDER if k in result["overall"]]
    head = f"{'scope':<28}{'n':>7}" + "".join(f"{k[:13]:>14}" for k in keys)
    lines = [title, head]
    lines.append(f"{'overall':<28}{result['count']:>7}" + "".join(f"{result['overall'][k]:>14.4f}" for k in keys))
    for sc, vals in result["per_scenario"].items():
        lines.append(f"{sc[:27]:<28}{vals['count']:>7}" + "".join(f"{vals.get(k, math.nan):>14.4f}" for k in keys))
    return "\n".join(lines)
