"""Training throughput (samples/s) of every trajectory variant, side by side in one run.

    python -m benchmarks.train_speed [--quick] [--cache /work/cache/interaction_s10] [--device cpu]

For each variant: `--steps` optimizer steps (forward on the posterior path, loss, backward, clipping, AdamW step)
on the same real batches (from the cache's train split; synthetic batches when no cache is found), after one
warm-up step; plus prior-path prediction throughput (the serving path). Variants are measured round-robin, one step
each per round, so load changes on a shared CPU hit all of them alike. Reports samples/s and the ratio to CVAE K=6.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.common import environment, write_result

DEFAULT_CACHE = "/work/cache/interaction_s10"


def _batches(cache: str, n: int, batch_size: int, seed: int) -> tuple[list, str]:
    if Path(cache, "manifest.json").is_file():
        from model.data.cache import open_split

        ds = open_split(cache, "train")
        rng = np.random.default_rng(seed)
        return [ds.get_batch(np.sort(rng.choice(len(ds), batch_size, replace=False))) for _ in range(n)], cache
    from model.trajectory.synthetic import synthetic_batch

    g = torch.Generator().manual_seed(seed)
    from model.data.batch import SampleConfig

    return [synthetic_batch(batch_size, g, SampleConfig(), neighbours=12, segments=60) for _ in range(n)], "synthetic"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--cache", default=DEFAULT_CACHE)
    p.add_argument("--steps", type=int, default=4)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--variants", nargs="*")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    from benchmarks.paper_figures import PAPER_TABLE1
    from model.trajectory.bundle import init_model
    from model.trajectory.config import get_variant
    from model.trajectory.inference import predict_modes
    from model.trajectory.losses import compute_loss

    names = args.variants or ([r[0] for r in PAPER_TABLE1] + ["tiny"])
    if args.quick:
        names, args.steps, args.batch_size = args.variants or ["tiny", "cvae_k6", "cuae_k65"], 2, 16
    device = torch.device(args.device)
    batches, source = _batches(args.cache, args.steps + 1, args.batch_size, 0)
    batches = [b.to(device) for b in batches]
    models, opts, gens = {}, {}, {}
    for name in names:
        cfg = get_variant(name)
        models[name] = init_model(cfg, 0).to(device)
        opts[name] = torch.optim.AdamW(models[name].parameters(), lr=cfg.train.lr)
        gens[name] = torch.Generator(device=device).manual_seed(0)
    times = {n: [] for n in names}
    pred_times = {n: [] for n in names}
    for step, batch in enumerate(batches):
        for name in names:
            model, cfg = models[name], models[name].cfg
            model.train()
            t0 = time.perf_counter()
            out = model(batch, gens[name])
            loss, _ = compute_loss(cfg, out, batch.fut_xy, batch.fut_mask)
            opts[name].zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.train.grad_clip)
            opts[name].step()
            if device.type == "cuda":
                torch.cuda.synchronize()
            dt = time.perf_counter() - t0
            model.eval()
            t1 = time.perf_counter()
            predict_modes(model, batch, method="clusters" if cfg.inference.method == "cxp" else None)
            dp = time.perf_counter() - t1
            if step > 0:  # the first round is the warm-up
                times[name].append(dt)
                pred_times[name].append(dp)
    result = {"source": source, "device": str(device), "batch_size": args.batch_size, "steps": args.steps,
              "quick": args.quick, "environment": environment(), "variants": {}}
    base = None
    for name in names:
        sps = args.batch_size / float(np.median(times[name]))
        pps = args.batch_size / float(np.median(pred_times[name]))
        cfg = models[name].cfg
        result["variants"][name] = {"train_samples_per_s": sps, "predict_samples_per_s": pps,
                                    "decoded_per_sample": cfg.sampling.num_samples * cfg.latent.components,
                                    "params": sum(p.numel() for p in models[name].parameters())}
        if name == "cvae_k6":
            base = sps
    if base:
        for v in result["variants"].values():
            v["train_ratio_vs_cvae_k6"] = v["train_samples_per_s"] / base
    write_result("train_speed_quick" if args.quick else "train_speed", result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
