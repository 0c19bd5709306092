"""The decoder's output activation, measured once: our Sigmoid against the UAE's Tanh (issue 13).

`python -m benchmarks.celeba_deviation [--quick] [--seconds S]` trains the CUAE of benchmarks.celeba_table (the same
budget: width, seed, batch, step recipe, data, validation faces) with the UAE's Tanh output for `--seconds` of one
process and one thread (resumable: state in /work/cache/celeba_deviation), then compares its validation
reconstruction MSE (the same 256 validation faces, the same metric as the table's learning curves) with the Sigmoid
CUAE's committed curve (benchmarks/results/celeba_curves.csv) at the same numbers of training samples seen (both
runs put a curve point every 30 batches from the same start, so the points coincide). `--quick` trains both
activations for a few seconds on the packaged digits set instead. Writes benchmarks/results/celeba_deviation.json
(`quick`: celeba_deviation_quick.json) and prints it as the last line.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from dataclasses import replace
from pathlib import Path

import torch

from benchmarks.celeba_table import BUDGETS, add_data_argument, missing_data, model_config, work_dir
from benchmarks.common import RESULTS_DIR, environment, write_result
from model.image.train import load_split, train

REFERENCE_CSV = RESULTS_DIR / "celeba_curves.csv"


def curve_of(cfg, output: str, seconds: float, work: Path, train_set, valid, log) -> list[dict]:
    """Train (or resume) the CUAE with `output` for `seconds` in all; its learning curve."""
    cfg = replace(cfg, seconds_budget=seconds, model=replace(cfg.model, net=replace(cfg.model.net, output=output)))
    state = train(cfg, train_set, out_dir=work / output, resume=True, log=log, valid_set=valid)
    return state.curve


def read_reference(path: Path, model: str = "cuae") -> list[dict]:
    with path.open() as f:
        return [{k: float(v) for k, v in r.items() if k != "model"} for r in csv.DictReader(f) if r["model"] == model]


def compare(tanh: list[dict], sigmoid: list[dict]) -> dict:
    """Validation reconstruction MSE of both at every common samples_seen, and the verdict at the last one."""
    ref = {int(p["samples_seen"]): p for p in sigmoid}
    pairs = [
        {"samples_seen": int(p["samples_seen"]), "tanh_valid_rec": p["valid_rec"],
         "sigmoid_valid_rec": ref[int(p["samples_seen"])]["valid_rec"]}
        for p in tanh if int(p["samples_seen"]) in ref
    ]  # fmt: skip
    if not pairs:
        raise SystemExit("no common samples_seen between the two curves")
    last = pairs[-1]
    tail = pairs[-5:]
    mean_ratio = sum(p["tanh_valid_rec"] / p["sigmoid_valid_rec"] for p in tail) / len(tail)
    return {
        "points": pairs,
        "at_samples_seen": last["samples_seen"],
        "tanh_valid_rec": last["tanh_valid_rec"],
        "sigmoid_valid_rec": last["sigmoid_valid_rec"],
        "tanh_over_sigmoid_last5": mean_ratio,
        "kept": "sigmoid" if mean_ratio >= 1.0 else "tanh",
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="digits set, both activations, a few seconds each")
    add_data_argument(parser)
    parser.add_argument("--seconds", type=float, default=1800.0, help="training seconds of the Tanh CUAE (in all)")
    parser.add_argument("--work", default=None, help="state folder (default /work/cache/celeba_deviation[_quick])")
    args = parser.parse_args(argv)
    mode = "quick" if args.quick else "full"
    budget = BUDGETS[mode]
    if missing_data(mode, args.data):
        return 2
    work = work_dir(args.work, "celeba_deviation", args.quick)
    torch.set_num_threads(budget.threads)
    cfg = model_config(budget, "cuae", args.data)
    train_set, valid = load_split(cfg.data, "train", cfg.data.max_samples), load_split(cfg.data, "valid")

    def log(msg: str) -> None:
        print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    seconds = budget.train_seconds_cap if args.quick else args.seconds
    tanh = curve_of(cfg, "tanh", seconds, work, train_set, valid, log)
    if args.quick:
        sigmoid, reference = curve_of(cfg, "sigmoid", seconds, work, train_set, valid, log), "trained in this run"
    else:
        sigmoid, reference = read_reference(REFERENCE_CSV), str(REFERENCE_CSV.relative_to(RESULTS_DIR.parents[1]))
    result = {
        "mode": mode,
        "model": "cuae (benchmarks.celeba_table's budget)",
        "width": cfg.model.net.width,
        "tanh_train_seconds": seconds,
        "sigmoid_reference": reference,
        "metric": "validation reconstruction MSE (pixels in [0, 1]) on the table's validation faces",
        **compare(tanh, sigmoid),
        "wall_s": round(time.perf_counter() - t0, 1),
        "environment": environment(),
    }
    write_result("celeba_deviation" + ("_quick" if args.quick else ""), result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
