"""Stage `eval` of benchmarks.table1_compact: score the trained jobs, bootstrap the findings, write Table I.

For every Table I row: the best checkpoint of its job (selected on the selection recordings, never on the reported
split); the CXP rows get the weights of their +clusters job and a conditional ex-post mixture fitted on training
latent pairs (pairing: the config's, model.expost.pair_latents). Every row and the constant-velocity baseline are
scored on every sample of the held-out validation recordings (model.trajectory.evaluate); the CXP mixture-NLL of
the conditional mixture itself (C (2D + 1) decodes per sample) on a seeded subset of `--cxp-nll-samples`.

Intervals: a paired bootstrap over the held-out samples (the same resampled indices for both rows of a
comparison, `--bootstrap` resamples, seed 0) gives the 95 % interval of each row's mean minADE / minFDE and of the
difference of each finding's pair; rows trained with several seeds also report the spread over seeds. Writes
benchmarks/results/table1.json (rows.<name>.metrics, .ci95, .epochs, .seeds; baseline; findings), the
markdown table, learning curves (CSV + PNG per job) and a reliability diagram per weighted row.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks.common import RESULTS_DIR, environment, locked, write_atomic, write_result
from benchmarks.paper_figures import PAPER_TABLE1, TRAINED_FROM
from benchmarks.table1_compact import JOBS, ROUNDS, job_dir, job_rounds, open_data, stored_schedule
from benchmarks.verdicts import fmt, over_seeds, verdict

LABELS = {v: label for v, label, _ in PAPER_TABLE1}
PAPER = {v: figs for v, _, figs in PAPER_TABLE1}
SEEDS = sorted({s for _, s in JOBS})  # every training seed a job of the table may have

# (label, row A, row B): "A better than B" is the paper's claim; the interval is of mean(A) - mean(B)
FINDINGS: tuple[tuple[str, str, str], ...] = (
    ("CUAE beats CVAE at K = M = 6", "cuae_k6", "cvae_k6"),
    ("CUAE beats CVAE at K = M = 65", "cuae_k65", "cvae_k65"),
    ("clusters beat raw samples at M = 6 (CVAE)", "cvae_clusters", "cvae_k6"),
    ("clusters beat raw samples at M = 6 (CUAE)", "cuae_clusters", "cuae_k6"),
    ("CUAE+clusters beats CVAE+clusters", "cuae_clusters", "cvae_clusters"),
    ("CXP improves CVAE+clusters", "cxp_cvae_clusters", "cvae_clusters"),
    ("CXP improves CUAE+clusters", "cxp_cuae_clusters", "cuae_clusters"),
    ("CXP-CUAE beats CXP-CVAE", "cxp_cuae_clusters", "cxp_cvae_clusters"),
    ("GMM-CUAE beats GMM-CVAE", "gmm_cuae", "gmm_cvae"),
    ("a GMM latent beats CUAE+clusters", "gmm_cuae", "cuae_clusters"),
)


def bootstrap_indices(n: int, resamples: int, seed: int = 0) -> np.ndarray:
    """(resamples, n) indices drawn with replacement: one shared set, so comparisons are paired."""
    return np.random.default_rng(seed).integers(0, n, size=(resamples, n))


def interval(values: np.ndarray, draws: np.ndarray) -> list[float]:
    """95 % percentile interval of the mean of `values` (n,) over the bootstrap draws (R, n)."""
    means = values[draws].mean(1)
    return [float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))]


def row_bundle(row: str, seed: int, args: argparse.Namespace, train_view) -> Path | None:
    """The bundle that scores `row`: its job's best checkpoint, or for CXP a fitted copy of the clusters job's."""
    from model.trajectory.bundle import load_model, rebundle
    from model.trajectory.config import get_variant
    from model.trajectory.fit_mixture import fit_bundle_mixture

    job = job_dir(Path(args.runs), TRAINED_FROM.get(row, row), seed)
    src = job / "checkpoints" / "best"
    if not (src / "manifest.json").exists() or not (args.partial or (job / "done.json").exists()):
        return None  # not trained yet, or still training: scored by a later run of this stage
    if row not in TRAINED_FROM:
        return src
    out = Path(args.runs) / f"{row}_compact_s{seed}" / "bundle"
    if (out / "mixture.json").exists() or any(out.glob("mixture*")):
        return out
    source_cfg = load_model(src, require_mixture=False)[0].cfg
    rebundle(src, out, source_cfg.replace(name=f"{row}_compact", inference=get_variant(f"{row}_compact").inference))
    t0 = time.perf_counter()
    fit = fit_bundle_mixture(out, train_view, seed=seed, max_samples=args.cxp_samples, max_iter=args.cxp_iter)
    fit.pop("loglik_history", None)
    (out.parent / "fit.json").write_text(json.dumps({**fit, "seconds": time.perf_counter() - t0}, default=float))
    return out


def evaluate_row(row: str, seed: int, args: argparse.Namespace) -> dict[str, Any] | None:
    from model.data.cache import open_split
    from model.trajectory.bundle import load_bundle
    from model.trajectory.calibration import fit_predictor_temperature
    from model.trajectory.config import get_variant
    from model.trajectory.evaluate import evaluate_predictor

    cfg = get_variant(f"{row}_compact")
    train_view, selection_view = open_data(args.cache, cfg.sample)
    bundle = row_bundle(row, seed, args, train_view)
    if bundle is None:
        return None
    val = open_split(args.cache, "val", sample=cfg.sample)
    predictor = load_bundle(bundle)
    rule = with_current_inference_rule(predictor, cfg)
    calibration = None
    if args.calibration_samples and cfg.inference.method != "raw":  # weighted modes: fit T on the selection files
        calibration = fit_predictor_temperature(predictor, selection_view, args.calibration_samples)
    n_eval = args.subset_samples if row in args.subset_rows else args.eval_samples
    ev = evaluate_predictor(predictor, val, max_samples=n_eval or None, scenarios=val.scenarios,
                            cxp_nll=False, keep_per_sample=True,
                            weight_temperature=calibration["temperature"] if calibration else None)
    if calibration:
        ev["tempered"]["fit"] = calibration
    if row in TRAINED_FROM and args.cxp_nll_samples:
        sub = evaluate_predictor(predictor, val, max_samples=args.cxp_nll_samples, cxp_nll=True)
        ev["overall"].update({k: v for k, v in sub["overall"].items() if k.startswith("nll_cxp")})
        ev["cxp_nll_samples"] = sub["count"]
    job = job_dir(Path(args.runs), TRAINED_FROM.get(row, row), seed)
    return {"bundle": str(bundle), "eval": ev, "job": job_info(job), "log": str(job / "log.csv"), **rule}


def with_current_inference_rule(predictor, cfg) -> dict[str, Any]:
    """Score with the row's inference-time sigma selection as the code has it now (it is not part of training: a
    bundle trained under an earlier rule is scored under the current one, and says so)."""
    import dataclasses

    stored = predictor.model.cfg.sampling.infer_heuristic
    if stored == cfg.sampling.infer_heuristic:
        return {}
    predictor.model.cfg = predictor.model.cfg.replace(
        sampling=dataclasses.replace(predictor.model.cfg.sampling, infer_heuristic=cfg.sampling.infer_heuristic))
    return {"infer_heuristic": {"bundle": stored, "scored_with": cfg.sampling.infer_heuristic}}


def job_info(job: Path) -> dict[str, Any]:
    """A job's rounds, training time and selection curve from its log.csv (every round, across restarts), and
    for a finished job its stop reason."""
    info = unfinished_job(job)
    if (job / "done.json").exists():
        info = {**json.loads((job / "done.json").read_text()), **{k: info[k] for k in ("train_s", "rounds")}}
    return info


def unfinished_job(job: Path) -> dict[str, Any]:
    """What a job still training has done so far (scored with --partial): rounds, time, selection curve."""
    import csv

    rows = list(csv.DictReader(open(job / "log.csv"))) if (job / "log.csv").exists() else []
    return {"rounds": len(rows), "train_s": sum(float(r["epoch_s"]) for r in rows),
            "selection_minADE": [float(r["val_minADE"]) for r in rows],
            "stopped_by": "the session's time (still training, best round so far)"}


# inference-time variants of trained rows, scored like a row (no training): the sigma-selection rule
INFER_VARIANTS: dict[str, tuple[str, dict[str, str]]] = {
    "cuae_k6@top_variance_pairs": ("cuae_k6", {"infer_heuristic": "top_variance_pairs"}),
    "gmm_cuae@mean_top_variance_pairs": ("gmm_cuae", {"infer_heuristic": "mean_top_variance_pairs"}),
}


def evaluate_infer_variant(key: str, args: argparse.Namespace) -> dict[str, Any] | None:
    """Score a row's trained bundle with another inference-time sampling rule (config.sampling fields)."""
    import dataclasses

    from model.data.cache import open_split
    from model.trajectory.bundle import load_bundle
    from model.trajectory.evaluate import evaluate_predictor

    row, changes = INFER_VARIANTS[key]
    bundle = job_dir(Path(args.runs), row, 0) / "checkpoints" / "best"
    if not (bundle / "manifest.json").exists() or not (job_dir(Path(args.runs), row, 0) / "done.json").exists():
        return None
    predictor = load_bundle(bundle)
    cfg = predictor.model.cfg
    predictor.model.cfg = cfg.replace(sampling=dataclasses.replace(cfg.sampling, **changes))
    val = open_split(args.cache, "val", sample=cfg.sample)
    n_eval = args.subset_samples if row in args.subset_rows else args.eval_samples  # the row's own samples
    ev = evaluate_predictor(predictor, val, max_samples=n_eval or None, scenarios=val.scenarios,
                            cxp_nll=False, keep_per_sample=True)
    return {"bundle": str(bundle), "eval": ev, "row": row, "changes": changes}


def store(cache_file: Path, key: str, value: dict[str, Any]) -> dict[str, Any]:
    """Add one scored row to the eval cache under a file lock (several workers may score rows at once)."""
    with locked(cache_file.with_suffix(".lock")):
        stored = json.loads(cache_file.read_text()) if cache_file.exists() else {}
        stored[key] = value
        write_atomic(cache_file, json.dumps(stored, default=float))  # read unlocked at every worker's start
    return stored


def paired_diff(a: dict[str, np.ndarray], b: dict[str, np.ndarray], key: str, draws_for) -> dict[str, Any]:
    """Mean of a - b in `key` on the samples both were scored on, with its paired-bootstrap 95 % interval
    (`draws_for(n)`: the resample indices for n samples) and both means."""
    va, vb = paired(a, b, key)
    diff = va - vb
    return {"diff": float(diff.mean()), "ci95": interval(diff, draws_for(len(diff))), "samples": int(len(diff)),
            "a": float(va.mean()), "b": float(vb.mean())}


def agreement_over_seeds(a: str, b: str, seeds: list[int], per_sample: dict[str, dict[str, np.ndarray]],
                         draws_for) -> dict[str, Any]:
    """Row a against row b in each of `seeds` (minADE, paired on each seed's samples) and the verdict over seeds
    (benchmarks.verdicts: every seed's interval must say so)."""
    per_seed = [paired_diff(per_sample[f"{a}_s{s}"], per_sample[f"{b}_s{s}"], "minADE", draws_for) for s in seeds]
    return {"seeds": list(seeds), "minADE_diff_per_seed": [d["diff"] for d in per_seed],
            "minADE_ci95_per_seed": [d["ci95"] for d in per_seed],
            "verdict": over_seeds([verdict(d["ci95"]) for d in per_seed])}


def paired(a: dict[str, np.ndarray], b: dict[str, np.ndarray], key: str) -> tuple[np.ndarray, np.ndarray]:
    """The per-sample values of two rows on the samples both were scored on (rows scored on a seeded subset are
    compared on that subset)."""
    ia = a["indices"] if "indices" in a else np.arange(len(a[key]))
    ib = b["indices"] if "indices" in b else np.arange(len(b[key]))
    common, pa, pb = np.intersect1d(ia, ib, return_indices=True)
    return a[key][pa], b[key][pb]


def save_curves(row: str, seed: int, log_csv: Path, curves_dir: Path) -> str | None:
    """Copy a job's log.csv into the results and draw its learning curve (selection minADE and loss per round)."""
    if not log_csv.exists():
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves_dir.mkdir(parents=True, exist_ok=True)
    dst = curves_dir / f"{row}_compact_s{seed}.csv"
    shutil.copy(log_csv, dst)
    import csv

    rows = list(csv.DictReader(open(dst)))
    rounds = [int(r["epoch"]) for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(8, 3))
    ax[0].plot(rounds, [float(r["val_minADE"]) for r in rows], "o-")
    ax[0].set(xlabel="round of training samples", ylabel="selection minADE (m)", title=f"{row} seed {seed}")
    ax[1].plot(rounds, [float(r["loss"]) for r in rows], "o-", color="C1")
    ax[1].set(xlabel="round", ylabel="training loss", yscale="symlog")
    fig.tight_layout()
    fig.savefig(dst.with_suffix(".png"), dpi=80)
    plt.close(fig)
    return str(dst.relative_to(RESULTS_DIR.parent.parent))


def score_jobs(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, dict[str, np.ndarray]]]:
    """Score every trained job (and inference variant) not yet in RUNS/eval_cache.json, and the baseline unless
    this is a --rows worker; returns (the stored results, the per-sample columns by job key)."""
    from model.data.cache import open_split
    from model.trajectory.baselines import ConstantVelocityPredictor
    from model.trajectory.evaluate import evaluate_predictor

    runs = Path(args.runs)
    cache_file = runs / "eval_cache.json"
    stored: dict[str, Any] = json.loads(cache_file.read_text()) if cache_file.exists() else {}
    per_sample: dict[str, dict[str, np.ndarray]] = {}
    for row in [v for v, _, _ in PAPER_TABLE1 if not args.rows or v in args.rows]:
        for seed in SEEDS:
            key = f"{row}_s{seed}"
            npz = runs / f"{key}_eval.npz"
            if key not in stored or not npz.exists():
                t0 = time.perf_counter()
                res = evaluate_row(row, seed, args)
                if res is None:
                    continue
                cols = res["eval"].pop("per_sample")
                np.savez(npz, indices=res["eval"].pop("indices"), **cols)
                res["eval_s"] = time.perf_counter() - t0
                stored = store(cache_file, key, res)
                print(f"[table1_report] {key}: minADE {res['eval']['overall']['minADE']:.3f} "
                      f"({res['eval_s']:.0f} s)", flush=True)
            stored[key]["job"] = job_info(job_dir(runs, TRAINED_FROM.get(row, row), seed))
            per_sample[key] = dict(np.load(npz))
    for key in [k for k in INFER_VARIANTS if not args.rows or INFER_VARIANTS[k][0] in args.rows]:
        npz = runs / f"{key}_eval.npz"
        if key not in stored or not npz.exists():
            res = evaluate_infer_variant(key, args)
            if res is None:
                continue
            np.savez(npz, indices=res["eval"].pop("indices"), **res["eval"].pop("per_sample"))
            stored = store(cache_file, key, res)
        per_sample[key] = dict(np.load(npz))
    if not args.rows and "baseline" not in stored:
        val = open_split(args.cache, "val")
        ev = evaluate_predictor(ConstantVelocityPredictor(), val, max_samples=args.eval_samples or None,
                                scenarios=val.scenarios, keep_per_sample=True)
        np.savez(runs / "baseline_eval.npz", indices=ev.pop("indices"), **ev.pop("per_sample"))
        stored = store(cache_file, "baseline", {"eval": ev})
    return stored, per_sample


def memoised_draws(resamples: int):
    """draws_for(n): the one shared set of bootstrap indices for n samples (so every comparison is paired)."""
    cache: dict[int, np.ndarray] = {}

    def draws_for(size: int) -> np.ndarray:
        if size not in cache:
            cache[size] = bootstrap_indices(size, resamples)
        return cache[size]

    return draws_for


def row_entry(row: str, res: dict[str, Any], cols: dict[str, np.ndarray], args: argparse.Namespace, draws_for,
              curves_dir: Path, s0: int) -> dict[str, Any]:
    """One row of the table: its figures with intervals, how it was trained and its learning curve."""
    job = res["job"]
    schedule = job.get("schedule", "plateau")
    return {"label": LABELS[row], "metrics": res["eval"]["overall"], "per_scenario": res["eval"]["per_scenario"],
            "count": res["eval"]["count"], "paper": PAPER[row],
            "ci95": {k: interval(cols[k], draws_for(len(cols[k]))) for k in ("minADE", "minFDE", "miss")},
            "epochs": job.get("rounds"), "round_samples": args.round_samples,
            "train_samples_seen": job.get("train_samples_seen"), "train_s": job.get("train_s"),
            "stopped_by": job.get("stopped_by"), "schedule": schedule,
            "torch_threads": job.get("torch_threads"), "compiled": job.get("compiled"),
            "plateau_patience": job.get("plateau_patience") if schedule == "plateau" else None,
            "warm_start": job.get("warm_start"),
            "selection_minADE": job.get("selection_minADE"),
            "curve": save_curves(row, s0, Path(res["log"]), curves_dir)}


def seed_spread(row: str, stored: dict[str, Any], s0: int, curves_dir: Path) -> dict[str, Any] | None:
    """A row's figures per seed with mean and standard deviation, when the runs directory has several seeds of it
    (their learning curves saved too); None for one seed."""
    extra = [s for s in SEEDS if f"{row}_s{s}" in stored]
    if len(extra) < 2:
        return None
    vals = {s: stored[f"{row}_s{s}"]["eval"]["overall"] for s in extra}
    out: dict[str, Any] = {str(s): {k: vals[s][k] for k in ("minADE", "minFDE", "miss")} for s in extra}
    for k in ("minADE", "minFDE"):
        arr = np.asarray([vals[s][k] for s in extra])
        out[f"{k}_mean"], out[f"{k}_std"] = float(arr.mean()), float(arr.std(ddof=1))
    for s in [s for s in extra if s != s0]:
        save_curves(row, s, Path(stored[f"{row}_s{s}"]["log"]), curves_dir)
    return out


def add_calibration(entry: dict[str, Any], row: str, ev: dict[str, Any], reliability_dir: Path) -> None:
    """The tempered weights' figures and a reliability diagram per weighted row (paper's and tempered weights)."""
    from model.viz.reliability import plot_reliability

    tempered = ev.get("tempered")
    if tempered:
        entry["calibrated"] = {k: tempered.get(k) for k in ("temperature", "ece_top", "brier", "nll_mix_3s",
                                                            "winner_prob", "fit")}
    if not ev["calibration"].get("weighted"):
        return
    reliability_dir.mkdir(parents=True, exist_ok=True)
    png = plot_reliability(ev["calibration"]["top_mode_bins"], reliability_dir / f"{row}.png", title=LABELS[row],
                           ece=ev["overall"].get("ece_top"), weighted=True)
    entry["reliability_png"] = str(Path(png).relative_to(RESULTS_DIR.parent.parent))
    if tempered:
        png = plot_reliability(tempered["top_mode_bins"], reliability_dir / f"{row}_calibrated.png",
                               title=f"{LABELS[row]}, T = {tempered['temperature']:.2f}",
                               ece=tempered["ece_top"], weighted=True)
        entry["calibrated"]["reliability_png"] = str(Path(png).relative_to(RESULTS_DIR.parent.parent))


def measured_findings(per_sample: dict[str, dict[str, np.ndarray]], s0: int, draws_for) -> list[dict[str, Any]]:
    """The paper's findings at the table's seed (paired minADE / minFDE differences) and, where the runs directory
    has several seeds of both rows, their verdict over seeds."""
    findings = []
    for label, a, b in FINDINGS:
        if f"{a}_s{s0}" not in per_sample or f"{b}_s{s0}" not in per_sample:
            continue
        finding: dict[str, Any] = {"claim": label, "a": a, "b": b}
        for k in ("minADE", "minFDE"):
            d = paired_diff(per_sample[f"{a}_s{s0}"], per_sample[f"{b}_s{s0}"], k, draws_for)
            finding[k] = {"diff": d["diff"], "ci95": d["ci95"], "verdict": verdict(d["ci95"]), "samples": d["samples"]}
        common = [s for s in SEEDS if f"{a}_s{s}" in per_sample and f"{b}_s{s}" in per_sample]
        if len(common) > 1:
            finding["seeds"] = agreement_over_seeds(a, b, common, per_sample, draws_for)
        findings.append(finding)
    return findings


def sigma_selection(stored: dict[str, Any], per_sample: dict[str, dict[str, np.ndarray]], s0: int,
                    draws_for) -> dict[str, Any]:
    """Each trained row scored under another inference rule, paired against the row's own rule."""
    out = {}
    for key, (row, changes) in INFER_VARIANTS.items():
        if key not in per_sample or f"{row}_s{s0}" not in per_sample:
            continue
        d = paired_diff(per_sample[key], per_sample[f"{row}_s{s0}"], "minADE", draws_for)
        out[key] = {"row": row, "inference": changes,
                    "metrics": {k: stored[key]["eval"]["overall"][k] for k in ("minADE", "minFDE", "miss")},
                    "minADE_diff_vs_row": d["diff"], "ci95": d["ci95"]}
    return out


def stage_eval(args: argparse.Namespace) -> int:
    stored, per_sample = score_jobs(args)
    if args.rows:  # a worker over some rows: the final report (no --rows) writes the table
        return 0
    runs = Path(args.runs)
    curves_dir, reliability_dir = RESULTS_DIR / f"{args.name}_curves", RESULTS_DIR / f"{args.name}_reliability"
    draws_for = memoised_draws(args.bootstrap)
    s0 = table_seed(runs)
    results: dict[str, Any] = {"environment": environment(), "rows": {}, "findings": [], "budget": budget(args),
                               "eval_samples": len(base_cols_of(runs)), "bootstrap_resamples": args.bootstrap,
                               "runs": str(runs), "table_seed": s0}
    if args.name != "table1":
        results["title"] = f": {args.name}, the jobs under {runs.name}"
    if s0:
        results["title"] = results.get("title", "") + f" (training seed {s0})"
    for row in [v for v, _, _ in PAPER_TABLE1 if f"{v}_s{s0}" in stored]:
        res = stored[f"{row}_s{s0}"]
        entry = row_entry(row, res, per_sample[f"{row}_s{s0}"], args, draws_for, curves_dir, s0)
        spread = seed_spread(row, stored, s0, curves_dir)
        if spread:
            entry["seeds"] = spread
        add_calibration(entry, row, res["eval"], reliability_dir)
        results["rows"][row] = entry
    base = stored["baseline"]["eval"]
    base_cols = dict(np.load(runs / "baseline_eval.npz"))
    results["baseline"] = {"label": "Constant velocity", "metrics": base["overall"], "count": base["count"],
                           "ci95": {k: interval(base_cols[k], draws_for(len(base_cols[k])))
                                    for k in ("minADE", "minFDE")}}
    results["findings"] = measured_findings(per_sample, s0, draws_for)
    results["sigma_selection"] = sigma_selection(stored, per_sample, s0, draws_for)
    results["vs_warm_start"] = gain_over_warm_start(runs, per_sample, draws_for, s0)
    if args.compare:  # e.g. the same jobs trained another way, side by side, scored on the same samples
        results["vs_compare"] = paired_with_runs(Path(args.compare), per_sample, draws_for, s0)
    best = min(results["rows"].values(), key=lambda r: r["metrics"]["minADE"]) if results["rows"] else None
    if best is not None:
        results["best_row"] = {"label": best["label"], "minADE": best["metrics"]["minADE"],
                               "minFDE": best["metrics"]["minFDE"], "target": {"minADE": 0.30, "minFDE": 0.85}}
    (RESULTS_DIR / f"{args.name}.md").write_text(markdown(results))
    write_result(args.name, results)
    return 0


def gain_over_warm_start(runs: Path, per_sample: dict[str, dict[str, np.ndarray]], draws_for,
                         seed: int = 0) -> dict[str, Any]:
    """Per row of the table's seed, this table minus the table its jobs were warm-started from (RUNS/schedule.json),
    paired on the same held-out samples: what the extra training bought. Empty without a warm start or its scored
    rows."""
    rec = stored_schedule(runs)
    return paired_with_runs(Path(rec["warm_start"]), per_sample, draws_for, seed) if rec.get("warm_start") else {}


def paired_with_runs(src: Path, per_sample: dict[str, dict[str, np.ndarray]], draws_for,
                     seed: int = 0) -> dict[str, Any]:
    """Per row of seed `seed` (the table's) scored here and under the runs directory `src` (its
    RUNS/<row>_s<seed>_eval.npz): this table minus that one on the same held-out samples, minADE and minFDE with
    paired-bootstrap 95 % intervals."""
    out: dict[str, Any] = {}
    suffix = f"_s{seed}"
    for key, cols in per_sample.items():
        npz = src / f"{key}_eval.npz"
        if not key.endswith(suffix) or not npz.exists():
            continue
        before = dict(np.load(npz))
        row = out.setdefault(key.removesuffix(suffix), {"from": str(src)})
        for k in ("minADE", "minFDE"):
            d = paired_diff(cols, before, k, draws_for)
            row[k] = {"before": d["b"], "after": d["a"], "diff": d["diff"], "ci95": d["ci95"]}
    return out


def base_cols_of(runs: Path) -> np.ndarray:
    """The baseline's per-sample minADE: its length is the number of scored samples."""
    return np.load(runs / "baseline_eval.npz")["minADE"]


def budget(args: argparse.Namespace) -> dict[str, Any]:
    return {"backbone": "_compact (model/trajectory/config.py)", "round_samples": args.round_samples,
            "rounds": {row: job_rounds(Path(args.runs), row) for row in ROUNDS},
            "schedule": schedule_text(Path(args.runs)), "selection": "6 seeded training recordings",
            "cxp_fit": {"samples": args.cxp_samples, "em_iter": args.cxp_iter},
            "jobs": [f"{r} seed {s}" for r, s in trained_jobs(Path(args.runs))]}


def schedule_text(runs: Path) -> str:
    """The training schedule of the jobs under `runs`: the compact configs' plateau rule, or what
    table1_compact's --schedule / --lr / --warm-start recorded in RUNS/schedule.json."""
    rec = stored_schedule(runs)
    if rec.get("schedule", "plateau") == "plateau":
        text = (f"AdamW lr {rec.get('lr', 2e-4):g} at batch 128, halved after every round whose selection minADE is "
                "not 1 % below the best before it, stopped at the P-th such round (P = plateau_patience per job: 3 "
                "unless --patience) or at the round budget")
    else:
        text = (f"AdamW at batch 128, lr {rec.get('lr', 2e-4):g} down to {rec.get('lr_min', 0.0):g} by a cosine over "
                "the round budget (one step per round; no stop rule)")
    if rec.get("precision"):
        text += f", the encoder's and decoder trunk's products in {rec['precision']} (autocast)"
    if rec.get("warm_start"):
        text += (f", each job a warm restart (fresh optimizer) from the best round of the same job under "
                 f"{Path(rec['warm_start']).name} (its rounds are not counted here)")
    return text


def table_seed(runs: Path) -> int:
    """The seed whose jobs make the table's rows, intervals and paired findings: 0, or the lowest seed trained
    under `runs` when it has no seed-0 job (a later seed of a table trained in its own runs directory)."""
    seeds = [s for _, s in trained_jobs(runs)]
    return 0 if not seeds or 0 in seeds else min(seeds)


def trained_jobs(runs: Path) -> list[tuple[str, int]]:
    """The (row, seed) jobs that have a run directory under `runs` (JOBS order, then any others, e.g. --jobs)."""
    found = {(row, seed) for row in ROUNDS for seed in range(10) if (job_dir(runs, row, seed) / "log.csv").exists()}
    return [j for j in JOBS if j in found] + sorted(found - set(JOBS))


def how_trained(row: dict[str, Any]) -> str:
    """', 2 torch threads, compiled' for the budget line: what the training time was bought with (jobs trained
    before table1_compact recorded it say nothing)."""
    if row.get("torch_threads") is None:
        return ""
    threads = row["torch_threads"]
    return f", {threads} torch thread{'s' if threads != 1 else ''}{', compiled' if row.get('compiled') else ''}"


def subset_note(results: dict[str, Any]) -> str:
    """Which rows were scored on a seeded subset of the held-out samples (--subset-rows), for the table's header."""
    fewer = [f"{r['label']} {r['count']:,}" for r in results["rows"].values()
             if r.get("count") and r["count"] < results["eval_samples"]]
    return f" (these on a seeded subset, --subset-rows: {', '.join(fewer)})" if fewer else ""


def markdown(results: dict[str, Any]) -> str:
    lines = [
        f"# Table I on INTERACTION, compact backbone (ours; the paper's in parentheses){results.get('title', '')}",
        "",
        f"Rows scored on all {results['eval_samples']} samples of the held-out validation recordings"
        f"{subset_note(results)}; 95 % intervals from a paired bootstrap over those samples "
        f"({results['bootstrap_resamples']} resamples).",
        "",
        f"Budget: {results['budget']['schedule']}; rounds of {results['budget']['round_samples']:,} training samples "
        f"(training split minus the {results['budget']['selection']} used for model selection); the best round "
        "on the selection recordings is scored. Per row: "
        + "; ".join(f"{r['label']} {r['epochs']} rounds in {(r['train_s'] or 0) / 60:.0f} min ({r['stopped_by']}"
                    f"{', P = ' + str(r['plateau_patience']) if r.get('plateau_patience') else ''}{how_trained(r)})"
                    for r in results["rows"].values() if r.get("train_s")) + ".",
        "",
        "| Model | rounds | minADE [95 % CI] | minFDE [95 % CI] | MR | mixNLL 3s | winNLL 3s | top-mode ECE | Brier |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results["rows"].values():
        m, p, ci = r["metrics"], r["paper"], r["ci95"]
        seeds = r.get("seeds")
        ade = f"{fmt(m['minADE'])} [{fmt(ci['minADE'][0])}, {fmt(ci['minADE'][1])}] ({fmt(p.get('minADE'))})"
        fde = f"{fmt(m['minFDE'])} [{fmt(ci['minFDE'][0])}, {fmt(ci['minFDE'][1])}] ({fmt(p.get('minFDE'))})"
        if seeds:
            n_seeds = len([k for k in seeds if k.isdigit()])
            ade += f"; {n_seeds} seeds {fmt(seeds['minADE_mean'])} +- {fmt(seeds['minADE_std'])}"
        lines.append(f"| {r['label']} | {r['epochs']} | {ade} | {fde} | {fmt(m.get('miss'))} | "
                     f"{fmt(m.get('nll_mix_3s'), 2)} | {fmt(m.get('nll_win_3s'), 2)} | {fmt(m.get('ece_top'))} | "
                     f"{fmt(m.get('brier'))} |")
    b = results["baseline"]["metrics"]
    lines.append(f"| Constant velocity | - | {fmt(b['minADE'])} | {fmt(b['minFDE'])} | {fmt(b.get('miss'))} | "
                 f"{fmt(b.get('nll_mix_3s'), 2)} | {fmt(b.get('nll_win_3s'), 2)} | n/a | n/a |")
    lines += ["", "## The paper's findings, measured (difference of mean minADE, A - B, with its paired 95 % CI)", "",
              "| claim (A better than B) | minADE diff [95 % CI] | verdict | minFDE diff [95 % CI] | verdict "
              "| minADE diff per seed (seed 0, 1, 2) |",
              "|---|---|---|---|---|---|"]
    for f in results["findings"]:
        a, d = f["minADE"], f["minFDE"]
        per_seed = f.get("seeds")
        only = f"seed {results.get('table_seed', 0)} only"
        seeds = (only if not per_seed else ", ".join(f"{x:+.3f}" for x in per_seed["minADE_diff_per_seed"])
                 + f" ({per_seed['verdict']})")
        lines.append(f"| {f['claim']} | {a['diff']:+.3f} [{a['ci95'][0]:+.3f}, {a['ci95'][1]:+.3f}] | {a['verdict']} "
                     f"| {d['diff']:+.3f} [{d['ci95'][0]:+.3f}, {d['ci95'][1]:+.3f}] | {d['verdict']} | {seeds} |")
    calibrated = {r["label"]: r["calibrated"] for r in results["rows"].values() if r.get("calibrated")}
    if calibrated:
        lines += ["", "## Mode weights calibrated by one temperature (fitted on the selection recordings; modes and "
                  "minADE unchanged)", "", "| Model | T | top-mode ECE | Brier | mixNLL 3s |", "|---|---|---|---|---|"]
        for label, c in calibrated.items():
            lines.append(f"| {label} | {fmt(c['temperature'], 2)} | {fmt(c['ece_top'])} | {fmt(c['brier'])} | "
                         f"{fmt(c['nll_mix_3s'], 2)} |")
    if results.get("sigma_selection"):
        lines += ["", "## Sigma selection at inference (the trained rows, another rule; minADE diff vs the row's rule)",
                  "", "| row @ inference rule | minADE | minFDE | diff vs the row [95 % CI] |", "|---|---|---|---|"]
        for key, v in results["sigma_selection"].items():
            m, ci = v["metrics"], v["ci95"]
            lines.append(f"| {key} | {fmt(m['minADE'])} | {fmt(m['minFDE'])} | {v['minADE_diff_vs_row']:+.3f} "
                         f"[{ci[0]:+.3f}, {ci[1]:+.3f}] |")
    titles = {"vs_warm_start": "What this stage bought over the jobs it was warm-started from",
              "vs_compare": "These jobs against the same jobs under --compare"}
    for key, title in titles.items():
        if results.get(key):
            lines += paired_lines(results[key], title)
    rs = results["budget"]["round_samples"]
    lines += ["", f"rounds = rounds of {rs:,} training samples (the training split has about 230,000); MR = "
              "INTERPRET miss rate; NLLs are 2-D Gaussian NLLs of the ground truth at 3 s; top-mode ECE = expected "
              "calibration error of the most likely mode's weight against its hit rate (the min-ADE mode), n/a for "
              "uniform weights."]
    return "\n".join(lines) + "\n"


def paired_lines(pairs: dict[str, Any], title: str) -> list[str]:
    """A markdown table of paired_with_runs' rows (this run = after, the other = before)."""
    labels = {v: label for v, label, _ in PAPER_TABLE1}
    lines = ["", f"## {title} (same held-out samples, after - before, paired 95 % CI)", "",
             "| Model | minADE before -> after | diff [95 % CI] | minFDE before -> after | diff [95 % CI] |",
             "|---|---|---|---|---|"]
    for row, g in pairs.items():
        a, f = g["minADE"], g["minFDE"]
        lines.append(f"| {labels.get(row, row)} | {fmt(a['before'])} -> {fmt(a['after'])} | {a['diff']:+.3f} "
                     f"[{a['ci95'][0]:+.3f}, {a['ci95'][1]:+.3f}] | {fmt(f['before'])} -> {fmt(f['after'])} | "
                     f"{f['diff']:+.3f} [{f['ci95'][0]:+.3f}, {f['ci95'][1]:+.3f}] |")
    return lines


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from benchmarks.table1_compact import DEFAULT_CACHE, DEFAULT_RUNS

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cache", default=DEFAULT_CACHE)
    p.add_argument("--runs", default=DEFAULT_RUNS)
    p.add_argument("--round-samples", type=int, default=20_000)
    p.add_argument("--cxp-samples", type=int, default=2000, help="training samples whose latent pairs fit CXP")
    p.add_argument("--cxp-iter", type=int, default=30)
    p.add_argument("--cxp-nll-samples", type=int, default=1000)
    p.add_argument("--bootstrap", type=int, default=1000)
    p.add_argument("--rows", nargs="*", default=[], help="only score these rows (a worker; no table written)")
    p.add_argument("--subset-rows", nargs="*", default=["gmm_cvae", "gmm_cuae"],
                   help="rows scored on a seeded subset of --subset-samples held-out samples (cost: 390 decodes)")
    p.add_argument("--subset-samples", type=int, default=5000)
    p.add_argument("--partial", action="store_true", help="also score jobs still training (their best so far)")
    p.add_argument("--compare", metavar="RUNS2", default="",
                   help="pair every seed-0 row with the same row scored under RUNS2 (its <job>_eval.npz, e.g. from "
                        "its own report run) on the same held-out samples: vs_compare in the JSON")
    p.add_argument("--name", default="table1", help="results/NAME.json, NAME.md, NAME_curves/, NAME_reliability/")
    p.add_argument("--eval-samples", type=int, default=0, help="score a seeded subset of this many (0: all)")
    p.add_argument("--calibration-samples", type=int, default=0,
                   help="weighted rows: fit the mode-weight temperature on this many selection samples (held-out "
                   "training recordings) and report the calibrated weights beside the paper's (0: off)")
    p.add_argument("--threads", type=int, default=1)
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    return stage_eval(args)


if __name__ == "__main__":
    raise SystemExit(main())
