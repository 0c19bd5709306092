"""benchmarks.train_speed's setups on synthetic batches (no cache): every setup holds the batches its warm-up and
timed steps use, and the two-core measurement (two threads, then two DDP processes) runs to its figures."""

import argparse

from benchmarks.train_speed import Setup, two_core_figures


def _args(tmp_path, steps=1):
    return argparse.Namespace(cache=str(tmp_path / "no-cache"), steps=steps, fast_batch=8, compile=False)


def test_a_setup_holds_the_warm_up_and_timed_batches(tmp_path):
    setup = Setup("tiny", True, 8, _args(tmp_path, steps=2))
    assert setup.source == "synthetic" and len(setup.batches) == 2 + 2
    for i in range(2 + 1):
        setup.step(i, record=i > 0)
    figures = setup.figures()
    assert figures["batch_size"] == 8 and figures["samples_per_s_cpu"] > 0 and len(setup.cpu) == 2


def test_the_bfloat16_setup_trains_the_fast_path_lowered(tmp_path):
    import torch

    setup = Setup("tiny", True, 8, _args(tmp_path), precision="bfloat16")
    assert setup.model.autocast_dtype == torch.bfloat16 and setup.fast
    for i in range(2):
        setup.step(i, record=i > 0)
    assert setup.figures()["samples_per_s_cpu"] > 0
    assert all(p.dtype == torch.float32 for p in setup.model.parameters())


def test_two_core_figures_run_both_forms(tmp_path):
    out = two_core_figures("tiny", _args(tmp_path))
    assert out["global_batch"] == 8 and out["ddp2_per_rank_batch"] == 4 and not out["compiled"]
    assert out["threads2_samples_per_s"] > 0 and out["ddp2_samples_per_s"] > 0
    assert out["train_samples_per_s"] == max(out["threads2_samples_per_s"], out["ddp2_samples_per_s"])


def test_a_counted_step_gives_the_flops_of_a_training_step(tmp_path):
    setup = Setup("tiny", True, 8, _args(tmp_path))
    setup.counted_step(0)
    assert 0 < setup.gflop_per_sample < 1 and not setup.cpu  # counted, not timed


def test_the_roofline_bounds_the_speedup_by_the_gemm_rate():
    from benchmarks.train_speed import gemm_gflops, roofline

    out = roofline(0.5, 100.0, 40.0, {"reference": 40.0})
    assert out["samples_per_s_at_gemm_rate"] == 200.0 and out["achieved_gflops_reference"] == 20.0
    assert out["max_speedup_vs_reference_one_core"] == 5.0 and out["max_speedup_vs_reference_two_cores"] == 10.0
    assert gemm_gflops(64, 64, 64, reps=2) > 0
