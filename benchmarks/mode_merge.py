"""Merging near-duplicate modes (model/trajectory/mode_merge.py): the weighted rows' calibration and accuracy.

    python -m benchmarks.mode_merge [--quick] --bundles LABEL=BUNDLE_OR_JOB ... [--radii 0 0.1 0.25 0.5 1]
        [--cache C] [--work W] [--threads 2]

benchmarks.calibration_fit found that no one temperature brings GMM-CUAE's top-mode ECE under 0.05: its standing
targets' component modes lie centimetres apart, so the min-ADE winner among them is noise. This benchmark measures
the product's answer, `inference.merge_radius_m` (modes within r metres of each other at every step become one, by
moment matching; then the temperature). Per bundle, one prediction pass over every selection sample (6 training
recordings held out of training) and every held-out sample (the 16 reported recordings) collects the untempered,
unmerged modes and the ground-truth futures (cached in W: the expensive part). Then for each radius r of the grid
the cached modes go through the product's output stage (`inference.finish_modes`) and `cuae evaluate`'s scoring
(`evaluate_predictor`, replaying the cached modes):
- the temperature is fitted on the merged selection modes (`calibration.fit_temperature` on every selection sample),
  as `cuae calibrate` does for a bundle with that radius;
- on the held-out samples: minADE / minFDE / miss rate / NLL / Brier and the top-mode ECE (bootstrap 95 % interval;
  all, standing and moving targets) under that temperature, the mean number of modes kept, and the paired-bootstrap
  interval of the minADE difference against r = 0.
The radius is chosen on the selection samples alone, by a rule fixed before any held-out figure was read: the
largest r of the grid whose selection minADE is at most 1 % above that of r = 0 (`chosen_radius_m`).

Writes benchmarks/results/mode_merge.json (`bundles.<label>.radii.<r>.{selection, heldout}`) and mode_merge.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch

from benchmarks.calibration_fit import ece_interval
from benchmarks.collected import STANDING_MPS, add_split_flags, bundle_splits, check_grid, quick_sizes
from benchmarks.common import publish
from benchmarks.verdicts import fmt
from model.metrics import top_mode_ece
from model.trajectory.config import InferenceConfig
from model.trajectory.mode_merge import check_radius
from model.types import ModePrediction

DEFAULT_CACHE = "/work/cache/interaction_s10"
DEFAULT_WORK = "/work/runs/mode_merge"
ECE_TARGET = 0.05
MAX_MINADE_COST = 0.01  # the radius rule: at most 1 % more selection minADE than no merging
MODE_FIELDS = ("xy", "yaw", "cov", "prob")
FIELDS = (*MODE_FIELDS, "fut_xy", "fut_yaw", "fut_mask")


def gather_modes(predictor: Any, ds: Any, n: int) -> dict[str, np.ndarray]:
    """The untempered, unmerged modes (xy, yaw, cov, prob) and ground truth (fut_xy, fut_yaw, fut_mask) with the
    scenario of the first n samples of `ds` (`benchmarks.collected` caches them per bundle and split)."""
    parts: dict[str, list[np.ndarray]] = {k: [] for k in (*FIELDS, "scenario")}
    for start in range(0, min(n, len(ds)), 256):
        batch = ds.get_batch(np.arange(start, min(start + 256, n, len(ds))))
        pred = predictor.predict(batch)
        for k, v in (("xy", pred.xy), ("yaw", pred.yaw), ("cov", pred.cov), ("prob", pred.prob),
                     ("fut_xy", batch.fut_xy), ("fut_yaw", batch.fut_yaw), ("fut_mask", batch.fut_mask)):
            parts[k].append(v.detach().cpu().numpy())
        parts["scenario"].append(np.asarray(batch.meta.get("scenario", ["all"] * batch.batch_size), dtype=str))
    return {k: np.concatenate(v) for k, v in parts.items()}


class Replay:
    """Cached modes as a dataset (ground truth only) and a predictor (the cached modes through the product's output
    stage, `inference.finish_modes`, under `inference`), for `evaluate_predictor` and `collect_weights`."""

    def __init__(self, arrays: dict[str, np.ndarray], inference: InferenceConfig) -> None:
        self.arrays, self.inference = arrays, inference

    def __len__(self) -> int:
        return len(self.arrays["prob"])

    def get_batch(self, rows: np.ndarray) -> SimpleNamespace:
        a = self.arrays
        return SimpleNamespace(rows=np.asarray(rows), batch_size=len(rows), fut_xy=torch.from_numpy(a["fut_xy"][rows]),
                               fut_yaw=torch.from_numpy(a["fut_yaw"][rows]),
                               fut_mask=torch.from_numpy(a["fut_mask"][rows]),
                               meta={"scenario": a["scenario"][rows].tolist()})

    def predict(self, batch: SimpleNamespace) -> ModePrediction:
        from model.trajectory.inference import finish_modes

        a, rows = self.arrays, batch.rows
        # in float64, as predict_modes' output stage runs (the cache holds the predictor's float32 output)
        modes = ModePrediction(*(torch.from_numpy(a[k][rows]).double() for k in ("xy", "yaw", "cov", "prob")),
                               method="replay")
        return finish_modes(modes, self.inference)


def _inference(bundle: Path) -> InferenceConfig:
    """The bundle's inference config (its method and mode count; the radius and temperature are set per run)."""
    from model.trajectory.config import ModelConfig

    return ModelConfig.from_dict(json.loads((bundle / "config.json").read_text())).inference


def fit_on_selection(sel: dict[str, np.ndarray], inference: InferenceConfig) -> float:
    """The temperature `cuae calibrate` would fit for a bundle with this radius, on every selection sample."""
    from model.trajectory.calibration import collect_weights, fit_temperature

    replay = Replay(sel, dataclasses.replace(inference, weight_temperature=1.0))
    return fit_temperature(*collect_weights(replay.predict, replay, len(replay), batch_size=1024))


def kept_modes(arrays: dict[str, np.ndarray]) -> float:
    """The mean number of modes of non-zero weight a planner gets (the service drops the zero-weight slots; the
    temperature keeps a zero weight zero)."""
    return float((arrays["prob"] > 0).sum(1).mean())


def merged(arrays: dict[str, np.ndarray], radius_m: float, chunk: int = 4096) -> dict[str, np.ndarray]:
    """`arrays` with its modes merged at radius_m, in float64 as the product's output stage merges them; the
    temperature is not applied (merging does not depend on it), so one merge serves the fit and every score."""
    from model.trajectory.mode_merge import merge_close_modes

    parts: dict[str, list[np.ndarray]] = {k: [] for k in MODE_FIELDS}
    for start in range(0, len(arrays["prob"]), chunk):
        rows = slice(start, start + chunk)
        modes = ModePrediction(*(torch.from_numpy(arrays[k][rows]).double() for k in MODE_FIELDS), method="replay")
        out = merge_close_modes(modes, radius_m)
        for k in MODE_FIELDS:
            parts[k].append(getattr(out, k).numpy())
    return arrays | {k: np.concatenate(v) for k, v in parts.items()}


SUMMARY_KEYS = ("minADE", "minFDE", "miss", "nll_mix_3s", "nll_win_3s", "brier", "top1_is_winner", "ece_top")


def scored(arrays: dict[str, np.ndarray], inference: InferenceConfig, stand: np.ndarray, resamples: int,
           seed: int) -> tuple[dict[str, Any], np.ndarray]:
    """`cuae evaluate`'s figures of the replayed modes, the ECE of standing / moving targets and its interval, and the
    per-sample minADE (for paired intervals)."""
    from model.trajectory.evaluate import evaluate_predictor

    replay = Replay(arrays, inference)
    ev = evaluate_predictor(replay, replay, batch_size=1024, cxp_nll=False, keep_per_sample=True)
    ps = ev["per_sample"]
    top_p, top_hit = ps["top_prob"], ps["top1_is_winner"]
    out = {k: ev["overall"][k] for k in SUMMARY_KEYS}
    out.update({"ece_ci95": ece_interval(top_p, top_hit, resamples, seed),
                "ece_top_standing": top_mode_ece(top_p[stand], top_hit[stand]),
                "ece_top_moving": top_mode_ece(top_p[~stand], top_hit[~stand]),
                "modes_kept": kept_modes(arrays)})
    return out, ps["minADE"]


def chosen_radius(radii: dict[str, Any]) -> float:
    """The rule: the largest radius whose selection minADE is at most MAX_MINADE_COST above that of r = 0."""
    base = radii["0.0"]["selection"]["minADE"]
    ok = [float(r) for r, v in radii.items() if v["selection"]["minADE"] <= base * (1 + MAX_MINADE_COST)]
    return max(ok)


def analyse(bundle: Path, sel: dict[str, np.ndarray], val: dict[str, np.ndarray], stands: tuple[np.ndarray, np.ndarray],
            args: argparse.Namespace) -> dict[str, Any]:
    """Every radius's selection fit and figures and held-out figures of one bundle, and the chosen radius."""
    from benchmarks.gmm_loss import paired_ci

    radii: dict[str, Any] = {}
    base_minade = None
    base = _inference(bundle)
    for r in sorted(set([0.0, *args.radii])):
        t0 = time.perf_counter()
        sel_r, val_r = merged(sel, r), merged(val, r)  # the replays below then only temper
        premerged = dataclasses.replace(base, merge_radius_m=0.0)
        temperature = fit_on_selection(sel_r, premerged)
        inference = dataclasses.replace(premerged, weight_temperature=temperature)
        selection, _ = scored(sel_r, inference, stands[0], args.resamples, args.seed)
        heldout, minade = scored(val_r, inference, stands[1], args.resamples, args.seed)
        base_minade = minade if base_minade is None else base_minade
        heldout["minADE_vs_unmerged"] = paired_ci(minade, base_minade, args.resamples)
        radii[str(r)] = {"radius_m": r, "temperature": temperature, "selection": selection, "heldout": heldout}
        print(f"{bundle}: r = {r} m, T = {temperature:.2f}, held-out ECE {heldout['ece_top']:.3f}, minADE "
              f"{heldout['minADE']:.4f} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    return {"bundle": str(bundle), "radii": radii, "chosen_radius_m": chosen_radius(radii)}


def markdown(result: dict[str, Any]) -> str:
    lines = ["# Merging near-duplicate modes: calibration and accuracy", "",
             f"Command: `{result['command']}`. Per radius r (modes within r metres of each other at every step merged, "
             "then the weight temperature fitted on every selection sample), the held-out figures on every sample "
             "of the 16 reported recordings; ECE is the top-mode ECE (all / standing / moving targets, standing: "
             f"< {STANDING_MPS} m/s at t0). The chosen radius (**bold**) is the largest whose *selection* minADE is "
             f"at most {MAX_MINADE_COST:.0%} above r = 0's.", "",
             "| bundle | r (m) | T | modes kept | minADE / minFDE (m) | MR | minADE vs r = 0 [95 % CI] "
             "| ECE all / standing / moving | ECE [95 % CI] | selection minADE, ECE |", "|---|---|---|---|---|---|---|"
             "---|---|---|"]
    for label, b in result["bundles"].items():
        for v in b["radii"].values():
            h, s, d = v["heldout"], v["selection"], v["heldout"]["minADE_vs_unmerged"]
            diff = " ".join((fmt(d["diff"], 4, sign=True), f"[{fmt(d['ci95'][0], 4, sign=True)},",
                             f"{fmt(d['ci95'][1], 4, sign=True)}]"))
            r = f"**{v['radius_m']:g}**" if v["radius_m"] == b["chosen_radius_m"] else f"{v['radius_m']:g}"
            lines.append(
                f"| {label} | {r} | {v['temperature']:.2f} | {h['modes_kept']:.2f} | {h['minADE']:.4f} / "
                f"{h['minFDE']:.4f} | {h['miss']:.3f} | {diff} | {fmt(h['ece_top'])} / {fmt(h['ece_top_standing'])} / "
                f"{fmt(h['ece_top_moving'])} | [{h['ece_ci95'][0]:.3f}, {h['ece_ci95'][1]:.3f}] | "
                f"{s['minADE']:.4f}, {fmt(s['ece_top'])} |")
    return "\n".join(lines) + "\n"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.mode_merge", description=__doc__.split("\n\n")[0])
    p.add_argument("--bundles", nargs="+", required=True, metavar="LABEL=BUNDLE")
    p.add_argument("--radii", type=float, nargs="+", default=[0.1, 0.25, 0.5, 1.0], help="metres (0 is always in)")
    p.add_argument("--cache", default=DEFAULT_CACHE)
    p.add_argument("--work", default=DEFAULT_WORK, help="the collected modes (outside the repository)")
    add_split_flags(p, "collect")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="300 samples of each split, radii 0 and 0.5, 50 resamples")
    p.add_argument("--name", default="mode_merge")
    args = p.parse_args(argv)
    check_grid(p, "--radii", args.radii, check_radius, "metres")
    if args.quick:
        quick_sizes(args)
        args.radii = [0.5]
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    out: dict[str, Any] = {}
    for label, bundle, sel, val, stands in bundle_splits(args, gather_modes, "mode_merge"):
        out[label] = analyse(bundle, sel, val, stands, args)
    publish(args.name, "mode_merge", argv,
            {"ece_target": ECE_TARGET, "max_minade_cost": MAX_MINADE_COST, "bundles": out}, markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
