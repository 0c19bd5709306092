"""The image models' departures from the UAE setup, each measured once against the alternative (issue 13).

    python -m benchmarks.celeba_deviation [--deviation output|injection] [--quick] [--seconds S]

`output`: the decoder's Sigmoid (ours) against the UAE's Tanh. `injection`: the posterior encoder's attributes
concatenated with the flattened conv features (ours, `NetConfig.attributes_at = "fc"`) against 40 constant attribute
planes beside the image at the first conv (`"input"`, the usual conditional image VAE; the paper does not say).
Each trains the CUAE of benchmarks.celeba_table (the same budget: width, seed, batch, step recipe, data, validation
faces) with the alternative for `--seconds` of one process and one thread (resumable: state in
/work/cache/celeba_deviation/<alternative>), then compares its validation reconstruction MSE (the same 256 validation
faces, the same metric as the table's learning curves; the validation loss beside it) with our CUAE's committed curve
(benchmarks/results/celeba_curves.csv) at the same numbers of training samples seen (both runs put a curve point
every 30 batches from the same start, so the points coincide); the alternative replaces our choice only when its
error is lower by more than 2 % (TIE_MARGIN, about one curve's point-to-point spread). `--quick` trains both choices
for a few seconds on the packaged digits set instead. Writes benchmarks/results/celeba_deviation.json (output) or
celeba_deviation_injection.json (`quick`: ..._quick.json) and prints it as the last line.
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


TIE_MARGIN = 0.02  # the point-to-point spread of one curve is 2-3 %: a smaller mean difference keeps our choice
DEVIATIONS = {  # name: (NetConfig field, the alternative, ours)
    "output": ("output", "tanh", "sigmoid"),
    "injection": ("attributes_at", "input", "fc"),
}


def curve_of(cfg, field: str, value: str, seconds: float, work: Path, train_set, valid, log) -> list[dict]:
    """Train (or resume) the CUAE with NetConfig.`field` = `value` for `seconds` in all; its learning curve."""
    net = replace(cfg.model.net, **{field: value})
    cfg = replace(cfg, seconds_budget=seconds, model=replace(cfg.model, net=net))
    state = train(cfg, train_set, out_dir=work / value, resume=True, log=log, valid_set=valid)
    return state.curve


def read_reference(path: Path, model: str = "cuae") -> list[dict]:
    with path.open() as f:
        return [{k: float(v) for k, v in r.items() if k != "model"} for r in csv.DictReader(f) if r["model"] == model]


def compare(alt: list[dict], ours: list[dict], alt_name: str, ours_name: str) -> dict:
    """Validation reconstruction MSE (and loss, where both curves have it) of both choices at every common
    samples_seen, and the verdict on the mean MSE ratio over the last five common points: the alternative is kept
    only when it is lower by more than TIE_MARGIN."""
    ref = {int(p["samples_seen"]): p for p in ours}
    pairs = []
    for p in alt:
        q = ref.get(int(p["samples_seen"]))
        if q is None:
            continue
        pair = {"samples_seen": int(p["samples_seen"]), f"{alt_name}_valid_rec": p["valid_rec"],
                f"{ours_name}_valid_rec": q["valid_rec"]}
        if "valid_loss" in p and "valid_loss" in q:
            pair |= {f"{alt_name}_valid_loss": p["valid_loss"], f"{ours_name}_valid_loss": q["valid_loss"]}
        pairs.append(pair)
    if not pairs:
        raise SystemExit("no common samples_seen between the two curves")
    last, tail = pairs[-1], pairs[-5:]
    mean_ratio = sum(p[f"{alt_name}_valid_rec"] / p[f"{ours_name}_valid_rec"] for p in tail) / len(tail)
    return {
        "points": pairs,
        "at_samples_seen": last["samples_seen"],
        f"{alt_name}_valid_rec": last[f"{alt_name}_valid_rec"],
        f"{ours_name}_valid_rec": last[f"{ours_name}_valid_rec"],
        f"{alt_name}_over_{ours_name}_last5": mean_ratio,
        "tie_margin": TIE_MARGIN,
        "within_tie_margin": abs(mean_ratio - 1.0) <= TIE_MARGIN,
        "kept": ours_name if mean_ratio >= 1.0 - TIE_MARGIN else alt_name,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--deviation", choices=sorted(DEVIATIONS), default="output",
                        help="output: Sigmoid vs Tanh; injection: attributes at the posterior's fc vs at its input")
    parser.add_argument("--quick", action="store_true", help="digits set, both choices, a few seconds each")
    add_data_argument(parser)
    parser.add_argument("--seconds", type=float, default=1800.0, help="training seconds of the alternative (in all)")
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
    field, alt_name, ours_name = DEVIATIONS[args.deviation]
    seconds = budget.train_seconds_cap if args.quick else args.seconds
    alt = curve_of(cfg, field, alt_name, seconds, work, train_set, valid, log)
    if args.quick:
        ours = curve_of(cfg, field, ours_name, seconds, work, train_set, valid, log)
        reference = "trained in this run"
    else:
        ours, reference = read_reference(REFERENCE_CSV), str(REFERENCE_CSV.relative_to(RESULTS_DIR.parents[1]))
    result = {
        "mode": mode,
        "deviation": args.deviation,
        "field": f"NetConfig.{field}",
        "model": "cuae (benchmarks.celeba_table's budget)",
        "width": cfg.model.net.width,
        f"{alt_name}_train_seconds": seconds,
        f"{ours_name}_reference": reference,
        "metric": "validation reconstruction MSE (pixels in [0, 1]) on the table's validation faces",
        **compare(alt, ours, alt_name, ours_name),
        "wall_s": round(time.perf_counter() - t0, 1),
        "environment": environment(),
    }
    name = "celeba_deviation" + ("" if args.deviation == "output" else f"_{args.deviation}")
    write_result(name + ("_quick" if args.quick else ""), result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
