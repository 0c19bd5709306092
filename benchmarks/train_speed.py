"""Training throughput of every trajectory variant: the plain reference step against the fast step, in one run.

    python -m benchmarks.train_speed [--quick] [--cache /work/cache/interaction_s10] [--variants ...]

Per variant, two setups train on the same real batches of the cache's train split (narrowed to each variant's
sample config; synthetic batches when no cache is found):
- reference: the plain modules (oneDNN convolutions, the step loop of the bicycle unroll, amax pool, for-loop
  AdamW) at batch 32, the setting of the profile in the convergence issue;
- fast: the fast path (model.trajectory.cvae.set_fast_path: same maths, tests/unit/trajectory/test_fast_path.py),
  fused AdamW, at the variant's training batch (128 for `_compact`; `--fast-batch`, 32, for the paper backbone: on
  this CPU its step is memory-bound and a sample costs more in a larger batch, cvae_k6 fast 25.9 / 21.1 / 17.9
  samples/s at batch 32 / 64 / 128, the reference 20.7 / 13.7 at 32 / 128);
- compiled: the fast path with its temporal CNNs and polyline encoder compiled (model.trajectory.compiled, what
  `cuae train --compile` runs; tests/unit/trajectory/test_compiled.py), same batch; its compile happens in the
  warm-up round (inductor's cache under $TORCHINDUCTOR_CACHE_DIR makes later runs start faster), `--no-compile`
  leaves it out.
One optimizer step (forward on the posterior path, loss, backward, clipping, AdamW) per setup per round, round-robin,
after a warm-up round, so load changes on a shared CPU hit both setups alike. Each step is timed twice: wall clock
and this process's CPU time (`time.process_time`, one torch thread). On a shared machine the CPU-time figure is the
code's throughput when it has a core to itself; `speedup_vs_reference` is the ratio of those for the fastest setup
(compiled, else fast; `speedup_fast_vs_reference` is the eager fast path's), and the wall-clock figures and the load
average are recorded beside it. Data loading is not timed (training prefetches it in a worker
thread while the step runs).

Both cores (`two_cores`, for the `_k6_compact` rows, wall clock, after the one-thread round so nothing else runs):
the fastest step (compiled unless `--no-compile`) with two torch threads in one process, and two DDP processes
(gloo, one thread each, as `torchrun --nproc-per-node 2 ... cuae train` runs them) that each step on half of the
training batch, so the global batch and the optimizer steps are one process's (model.trajectory.ddp.rank_batch);
samples/s = global batch / median step.

Roofline (`roofline` per variant, `gemm_gflops_one_thread` at the top): the fast setup's warm-up step runs under
torch's FlopCounterMode (matmul and convolution FLOPs, forward and backward; element-wise work is not counted, so the
bound below is generous), and float32 GEMMs of the models' shapes are timed on one thread in the same run. At the
best measured GEMM rate a step of that many FLOPs could train at most `samples_per_s_at_gemm_rate` samples/s on one
core, which bounds the speedup at the same maths: `max_speedup_vs_reference_one_core`, and twice that on two cores
(`max_speedup_vs_reference_two_cores`, perfect scaling assumed).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks.common import environment, write_result
from benchmarks.paper_figures import PAPER_TABLE1

DEFAULT_CACHE = "/work/cache/interaction_s10"
REFERENCE_BATCH = 32


def _batches(cache: str, sample_cfg, n: int, batch_size: int, seed: int) -> tuple[list, str]:
    if Path(cache, "manifest.json").is_file():
        from model.data.cache import open_split

        ds = open_split(cache, "train", sample=sample_cfg)
        rng = np.random.default_rng(seed)
        return [ds.get_batch(np.sort(rng.choice(len(ds), batch_size, replace=False))) for _ in range(n)], cache
    from model.trajectory.synthetic import synthetic_batch

    g = torch.Generator().manual_seed(seed)
    return [synthetic_batch(batch_size, g, sample_cfg, neighbours=12, segments=48) for _ in range(n)], "synthetic"


def optimizer_step(model, core, opt, batch, gen) -> None:
    """One training step: forward on the posterior path (`model`: the core or its DDP wrapper), loss, backward,
    clipping of the core's gradients, optimizer step."""
    from model.trajectory.losses import compute_loss

    out = model(batch, gen)
    loss, _ = compute_loss(core.cfg, out, batch.fut_xy, batch.fut_mask)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(core.parameters(), core.cfg.train.grad_clip)
    opt.step()


class Setup:
    """One model + optimizer + batches, stepped and timed."""

    def __init__(self, name: str, fast: bool, batch_size: int, args: argparse.Namespace,
                 compiled: bool = False, precision: str = "float32") -> None:
        from model.trajectory.bundle import init_model
        from model.trajectory.compiled import compile_fast_path
        from model.trajectory.config import get_variant
        from model.trajectory.cvae import set_fast_path, set_train_precision

        cfg = get_variant(name)
        self.model = set_train_precision(set_fast_path(init_model(cfg, 0), fast), precision).train()
        if compiled:
            compile_fast_path(self.model)
        self.opt = torch.optim.AdamW(self.model.parameters(), lr=cfg.train.lr, fused=fast)
        self.gen = torch.Generator().manual_seed(0)
        # the warm-up step(s) and the timed ones (two_core_figures warms up twice)
        self.batches, self.source = _batches(args.cache, cfg.sample, args.steps + 2, batch_size, 0)
        self.batch_size, self.fast = batch_size, fast
        self.wall: list[float] = []
        self.cpu: list[float] = []
        self.gflop_per_sample = float("nan")  # set by counted_step

    def step(self, i: int, record: bool) -> None:
        w0, c0 = time.perf_counter(), time.process_time()
        optimizer_step(self.model, self.model, self.opt, self.batches[i], self.gen)
        if record:
            self.wall.append(time.perf_counter() - w0)
            self.cpu.append(time.process_time() - c0)

    def counted_step(self, i: int) -> None:
        """Step i (not timed) under FlopCounterMode: `gflop_per_sample` of one optimizer step."""
        from torch.utils.flop_counter import FlopCounterMode

        with FlopCounterMode(display=False) as counter:
            self.step(i, record=False)
        self.gflop_per_sample = counter.get_total_flops() / self.batch_size / 1e9

    def figures(self) -> dict[str, float]:
        return {"batch_size": self.batch_size, "samples_per_s_cpu": self.batch_size / float(np.median(self.cpu)),
                "samples_per_s_wall": self.batch_size / float(np.median(self.wall))}


def _ddp_worker(rank: int, world: int, port: int, name: str, steps: int, cache: str, out_file: str,
                compiled: bool, global_batch: int) -> None:
    """One rank of the two-process measurement: DDP over gloo, one torch thread, 1/world of the global batch."""
    import json

    import torch.distributed as dist

    from model.trajectory.bundle import init_model
    from model.trajectory.compiled import compile_fast_path
    from model.trajectory.config import get_variant
    from model.trajectory.cvae import set_fast_path

    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world)
    try:
        cfg = get_variant(name)
        per_rank = global_batch // world
        core = set_fast_path(init_model(cfg, 0), True).train()
        if compiled:
            compile_fast_path(core)
        model = torch.nn.parallel.DistributedDataParallel(core)
        opt = torch.optim.AdamW(core.parameters(), lr=cfg.train.lr, fused=True)
        gen = torch.Generator().manual_seed(rank)
        batches, _ = _batches(cache, cfg.sample, steps + 2, per_rank, seed=rank)
        walls = []
        for batch in batches:
            dist.barrier()
            w0 = time.perf_counter()
            optimizer_step(model, core, opt, batch, gen)
            dist.barrier()
            walls.append(time.perf_counter() - w0)
        if rank == 0:
            Path(out_file).write_text(json.dumps({"per_rank_batch": per_rank, "step_s": walls[2:]}))
    finally:
        dist.destroy_process_group()


def two_core_figures(name: str, args: argparse.Namespace) -> dict[str, Any]:
    """Samples/s of `name`'s fast step on both cores: two threads in one process, and two DDP processes."""
    import json
    import socket
    import tempfile

    import torch.multiprocessing as mp

    setup = Setup(name, True, fast_batch(name, args), args, compiled=args.compile)
    torch.set_num_threads(2)
    try:
        walls = []
        for i in range(args.steps + 2):
            w0 = time.perf_counter()
            setup.step(i, record=False)
            walls.append(time.perf_counter() - w0)
    finally:
        torch.set_num_threads(1)
    threads2 = setup.batch_size / float(np.median(walls[2:]))  # two warm-up steps (compiling, then 2 threads)
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    with tempfile.TemporaryDirectory() as tmp:
        out_file = str(Path(tmp) / "rank0.json")
        mp.spawn(_ddp_worker, nprocs=2, join=True,
                 args=(2, port, name, args.steps, args.cache, out_file, args.compile, setup.batch_size))
        ddp = json.loads(Path(out_file).read_text())
    ddp2 = setup.batch_size / float(np.median(ddp["step_s"]))
    return {"global_batch": setup.batch_size, "threads2_samples_per_s": threads2,
            "ddp2_samples_per_s": ddp2, "ddp2_per_rank_batch": ddp["per_rank_batch"],
            "train_samples_per_s": max(threads2, ddp2), "best": "ddp2" if ddp2 >= threads2 else "threads2",
            "compiled": args.compile}


GEMM_SHAPES = ((2048, 2048, 2048), (4096, 128, 128), (4096, 256, 768), (15872, 128, 128), (15872, 64, 128))


def gemm_gflops(m: int, k: int, n: int, reps: int = 10) -> float:
    """Float32 GEMM rate (m x k @ k x n) on this process's threads, from the median CPU time of `reps` products."""
    a, b = torch.randn(m, k), torch.randn(k, n)
    for _ in range(2):
        a @ b
    times = []
    for _ in range(reps):
        c0 = time.process_time()
        a @ b
        times.append(time.process_time() - c0)
    return 2 * m * k * n / max(float(np.median(times)), 1e-9) / 1e9


def roofline(gflop_per_sample: float, gemm_gflops_best: float, reference_samples_per_s: float,
             achieved: dict[str, float]) -> dict[str, float]:
    """The most a step of `gflop_per_sample` could train at the best measured GEMM rate, against the reference."""
    bound = gemm_gflops_best / gflop_per_sample
    return {"gflop_per_sample": gflop_per_sample,
            **{f"achieved_gflops_{k}": gflop_per_sample * v for k, v in achieved.items()},
            "samples_per_s_at_gemm_rate": bound,
            "max_speedup_vs_reference_one_core": bound / reference_samples_per_s,
            "max_speedup_vs_reference_two_cores": 2 * bound / reference_samples_per_s}


def variant_setups(name: str, args: argparse.Namespace) -> dict[str, Setup]:
    """The setups of one variant, in stepping order: reference, fast, then compiled and bfloat16 where asked."""
    batch = fast_batch(name, args)
    setups = {"reference": Setup(name, False, REFERENCE_BATCH, args), "fast": Setup(name, True, batch, args)}
    if args.compile:
        setups["compiled"] = Setup(name, True, batch, args, compiled=True)
    if args.bfloat16:
        setups["bfloat16"] = Setup(name, True, batch, args, precision="bfloat16")
    return setups


def fast_batch(name: str, args: argparse.Namespace) -> int:
    from model.trajectory.config import get_variant

    return get_variant(name).train.batch_size if name.endswith("_compact") else args.fast_batch


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--cache", default=DEFAULT_CACHE)
    p.add_argument("--steps", type=int, default=3, help="timed steps per setup (after one warm-up)")
    p.add_argument("--fast-batch", type=int, default=32, help="batch of the fast setup of paper-backbone rows")
    p.add_argument("--variants", nargs="*")
    p.add_argument("--no-compile", dest="compile", action="store_false",
                   help="leave out the compiled setup (e.g. no C++ compiler)")
    p.add_argument("--no-bfloat16", dest="bfloat16", action="store_false",
                   help="leave out the bfloat16 setup (the eager fast path with train.precision bfloat16)")
    p.add_argument("--name", default=None,
                   help="results file name (default train_speed, --quick train_speed_quick), e.g. for a subset of "
                        "--variants beside the committed full run")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    paper = [r[0] for r in PAPER_TABLE1]
    names = args.variants or [*paper, *(f"{n}_compact" for n in paper if not n.startswith("cxp_"))]
    if args.quick:  # within a minute: no compiling (a cold compile alone takes about two)
        names, args.steps, args.fast_batch = args.variants or ["tiny", "cvae_k6_compact"], 1, 32
        args.compile = False
    if args.compile:
        from model.trajectory.compiled import compiler_missing

        if missing := compiler_missing():
            p.error(f"{missing}; run with --no-compile")
        # every variant's models stay alive side by side, each with its own compiled variants
        torch._dynamo.config.recompile_limit = torch._dynamo.config.accumulated_recompile_limit = 1024
    setups = {n: variant_setups(n, args) for n in names}
    load0 = os.getloadavg()[0]
    for i in range(args.steps + 1):
        for variant in setups.values():
            for key, s in variant.items():
                if i == 0 and key == "fast":  # the warm-up of the eager fast path counts the step's FLOPs
                    s.counted_step(i)
                else:
                    s.step(i, record=i > 0)
    shapes = GEMM_SHAPES[:2] if args.quick else GEMM_SHAPES
    gemm = {"x".join(map(str, shape)): gemm_gflops(*shape) for shape in shapes}
    result: dict[str, Any] = {
        "source": next(iter(setups.values()))["reference"].source, "steps": args.steps, "quick": args.quick,
        "threads": 1, "reference_batch": REFERENCE_BATCH, "compiled": args.compile, "bfloat16": args.bfloat16,
        "load_average": [load0, os.getloadavg()[0]], "gemm_gflops_one_thread": gemm,
        "environment": environment(), "timing": "median per step; speedup from CPU time (see the docstring)",
        "variants": {},
    }
    for name, variant in setups.items():
        figs = {k: s.figures() for k, s in variant.items()}
        r, f = figs["reference"], figs["fast"]
        best = figs.get("compiled", f)
        lowered = figs.get("bfloat16")
        result["variants"][name] = {
            "reference": r, "fast": f, **({"compiled": best} if "compiled" in figs else {}),
            # not the same maths (bfloat16 products): beside the speedups, never in them
            **({"bfloat16": lowered, "bfloat16_samples_per_s": lowered["samples_per_s_cpu"],
                "bfloat16_vs_fast": lowered["samples_per_s_cpu"] / f["samples_per_s_cpu"]} if lowered else {}),
            "train_samples_per_s": best["samples_per_s_cpu"],
            "speedup_vs_reference": best["samples_per_s_cpu"] / r["samples_per_s_cpu"],
            "speedup_vs_reference_wall": best["samples_per_s_wall"] / r["samples_per_s_wall"],
            "speedup_fast_vs_reference": f["samples_per_s_cpu"] / r["samples_per_s_cpu"],
            "params": sum(q.numel() for q in variant["fast"].model.parameters()),
            "roofline": roofline(variant["fast"].gflop_per_sample, max(gemm.values()), r["samples_per_s_cpu"],
                                 {"reference": r["samples_per_s_cpu"], "fastest": best["samples_per_s_cpu"]}),
        }
    for name in [n for n in names if n.endswith("_k6_compact")]:
        result["variants"][name]["two_cores"] = two_core_figures(name, args)
    result["load_average"].append(os.getloadavg()[0])
    write_result(args.name or ("train_speed_quick" if args.quick else "train_speed"), result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
