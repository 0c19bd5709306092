"""benchmarks.table1_report: a bundle is scored under its row's current inference rule; the round budget used."""

from __future__ import annotations

import dataclasses
import json
from types import SimpleNamespace

import pytest

from benchmarks.table1_compact import ROUNDS, job_rounds
from benchmarks.table1_report import with_current_inference_rule
from model.trajectory.config import get_variant


def _predictor_with(cfg):
    return SimpleNamespace(model=SimpleNamespace(cfg=cfg))


def test_a_bundle_trained_under_an_older_rule_is_scored_under_the_current_one_and_says_so():
    current = get_variant("cuae_k6_compact")
    assert current.sampling.infer_heuristic == "random_pairs"  # one rule in training and at inference
    old = current.replace(sampling=dataclasses.replace(current.sampling, infer_heuristic="top_variance_pairs"))
    pred = _predictor_with(old)
    info = with_current_inference_rule(pred, current)
    assert pred.model.cfg.sampling.infer_heuristic == "random_pairs"
    assert pred.model.cfg.sampling.train_heuristic == old.sampling.train_heuristic
    assert info == {"infer_heuristic": {"bundle": "top_variance_pairs", "scored_with": "random_pairs"}}


def test_a_bundle_under_the_current_rule_is_left_alone():
    cfg = get_variant("gmm_cuae_compact")
    assert cfg.sampling.infer_heuristic == cfg.sampling.train_heuristic == "mean_random_pairs"
    pred = _predictor_with(cfg)
    assert with_current_inference_rule(pred, cfg) == {}
    assert pred.model.cfg is cfg


def test_round_budget_reads_the_override_file(tmp_path):
    assert job_rounds(tmp_path, "cuae_k6") == ROUNDS["cuae_k6"]
    (tmp_path / "rounds.json").write_text(json.dumps({"gmm_cuae": 1}))
    assert job_rounds(tmp_path, "gmm_cuae") == 1
    assert job_rounds(tmp_path, "cuae_k6") == ROUNDS["cuae_k6"]


def test_jobs_option_selects_rows_and_seeds_and_refuses_unknown_rows():
    import pytest

    from benchmarks.table1_compact import JOBS, parse_args, selected_jobs

    assert selected_jobs(parse_args([])) == JOBS
    assert selected_jobs(parse_args(["--max-jobs", "2"])) == JOBS[:2]
    chosen = selected_jobs(parse_args(["--jobs", "cuae_clusters:0", "cvae_clusters:3"]))
    assert chosen == (("cuae_clusters", 0), ("cvae_clusters", 3))
    for bad in ("cxp_cuae_clusters:0", "cuae_k6", "cuae_k6:x"):
        with pytest.raises(SystemExit, match="--jobs"):
            selected_jobs(parse_args(["--jobs", bad]))


def test_the_budget_lists_the_jobs_that_have_run_directories(tmp_path):
    from benchmarks.table1_compact import job_dir
    from benchmarks.table1_report import trained_jobs

    for row, seed in (("cvae_clusters", 0), ("cuae_clusters", 0), ("cuae_k6", 4)):
        job_dir(tmp_path, row, seed).mkdir()
        (job_dir(tmp_path, row, seed) / "log.csv").write_text("epoch\n")
    job_dir(tmp_path, "cuae_k6", 0).mkdir()  # claimed, never logged a round: not listed
    assert trained_jobs(tmp_path) == [("cuae_clusters", 0), ("cvae_clusters", 0), ("cuae_k6", 4)]


def test_a_runs_directory_without_seed_0_jobs_makes_its_table_of_its_lowest_seed(tmp_path):
    from benchmarks.table1_compact import job_dir
    from benchmarks.table1_report import table_seed

    assert table_seed(tmp_path) == 0  # nothing trained yet
    for row, seed in (("gmm_cuae", 2), ("gmm_cvae", 1), ("gmm_cuae", 1)):
        job_dir(tmp_path, row, seed).mkdir()
        (job_dir(tmp_path, row, seed) / "log.csv").write_text("epoch\n")
    assert table_seed(tmp_path) == 1
    job_dir(tmp_path, "cuae_k6", 0).mkdir()
    (job_dir(tmp_path, "cuae_k6", 0) / "log.csv").write_text("epoch\n")
    assert table_seed(tmp_path) == 0


def _scored_runs(tmp_path, names: tuple[str, str], n: int, stored: dict[str, tuple[float, float]]):
    """Two runs directories; the first holds per-sample scores (constant minADE, minFDE) of the `stored` jobs."""
    import numpy as np

    dirs = [tmp_path / name for name in names]
    for d in dirs:
        d.mkdir()
    for key, (ade, fde) in stored.items():
        np.savez(dirs[0] / f"{key}_eval.npz", indices=np.arange(n), minADE=np.full(n, ade), minFDE=np.full(n, fde))
    return dirs


def _cols(indices, ade: float, fde: float) -> dict:
    import numpy as np

    return {"indices": indices, "minADE": np.full(len(indices), ade), "minFDE": np.full(len(indices), fde)}


def test_the_gain_over_a_warm_start_is_paired_on_the_same_samples(tmp_path):
    import numpy as np

    from benchmarks.table1_report import bootstrap_indices, gain_over_warm_start, schedule_text

    before, after = _scored_runs(tmp_path, ("stage1", "stage2"), 50, {"cuae_clusters_s0": (0.4, 1.0)})
    cols = _cols(np.arange(50)[10:], 0.3, 0.9)
    assert gain_over_warm_start(after, {"cuae_clusters_s0": cols}, lambda n: bootstrap_indices(n, 20)) == {}
    (after / "schedule.json").write_text(json.dumps({"schedule": "cosine", "lr": 1e-4, "warm_start": str(before)}))
    gain = gain_over_warm_start(after, {"cuae_clusters_s0": cols}, lambda n: bootstrap_indices(n, 20))
    assert gain["cuae_clusters"]["minADE"]["diff"] == pytest.approx(-0.1)
    assert gain["cuae_clusters"]["minFDE"]["ci95"] == pytest.approx([-0.1, -0.1])
    assert "cosine" in schedule_text(after) and "warm restart" in schedule_text(after)
    assert "halved" in schedule_text(before)


def test_compared_runs_are_paired_and_tabled_and_the_precision_is_stated(tmp_path):
    import argparse

    import numpy as np

    from benchmarks.table1_compact import schedule_overrides, schedule_record
    from benchmarks.table1_report import bootstrap_indices, paired_lines, paired_with_runs, schedule_text

    other, this = _scored_runs(tmp_path, ("float32", "bfloat16"), 30,
                               {"cuae_clusters_s0": (0.35, 1.0), "cuae_clusters_s1": (9.0, 9.0)})
    cols = _cols(np.arange(30), 0.33, 0.95)
    pairs = paired_with_runs(other, {"cuae_clusters_s0": cols, "cuae_clusters_s1": cols},
                             lambda n: bootstrap_indices(n, 20))
    assert list(pairs) == ["cuae_clusters"]  # seed-0 rows only, as the table
    seed1 = paired_with_runs(other, {"cuae_clusters_s0": cols, "cuae_clusters_s1": cols},
                             lambda n: bootstrap_indices(n, 20), seed=1)  # a table of seed 1 pairs its own rows
    assert seed1["cuae_clusters"]["minADE"]["before"] == pytest.approx(9.0)
    assert pairs["cuae_clusters"]["minADE"]["diff"] == pytest.approx(-0.02)
    assert pairs["cuae_clusters"]["minFDE"]["before"] == pytest.approx(1.0)
    table = "\n".join(paired_lines(pairs, "Against float32"))
    assert "Against float32" in table and "0.350 -> 0.330" in table and "-0.050" in table
    args = argparse.Namespace(schedule="", lr=0.0, lr_min=None, precision="bfloat16", warm_start="")
    assert schedule_overrides(args) == {"precision": "bfloat16"}  # reaches TrainConfig.precision of every job
    (this / "schedule.json").write_text(json.dumps(schedule_record(args)))
    assert "bfloat16 (autocast)" in schedule_text(this) and "autocast" not in schedule_text(other)


def test_the_budget_line_says_what_the_training_time_was_bought_with():
    from benchmarks.table1_report import how_trained

    assert how_trained({"torch_threads": 2, "compiled": True}) == ", 2 torch threads, compiled"
    assert how_trained({"torch_threads": 1, "compiled": False}) == ", 1 torch thread"
    assert how_trained({"train_s": 10.0}) == ""  # a job trained before the settings were recorded


def test_a_finding_over_seeds_in_one_runs_directory_needs_every_seed_interval():
    import numpy as np

    from benchmarks.table1_report import agreement_over_seeds, bootstrap_indices

    rng = np.random.default_rng(0)
    base = rng.uniform(0.2, 0.4, 2000)
    noise = rng.normal(0, 0.01, 2000)
    per_sample = {"a_s0": {"minADE": base - 0.02 + noise}, "b_s0": {"minADE": base},
                  "a_s1": {"minADE": base - 0.01 + noise}, "b_s1": {"minADE": base},
                  "a_s2": {"minADE": base + noise}, "b_s2": {"minADE": base}}  # seed 2: no difference

    def draws_for(n):
        return bootstrap_indices(n, 200)

    both = agreement_over_seeds("a", "b", [0, 1], per_sample, draws_for)
    assert both["verdict"] == "holds in every seed" and both["seeds"] == [0, 1]
    assert both["minADE_diff_per_seed"][0] < both["minADE_diff_per_seed"][1] < 0
    assert all(hi < 0 for _, hi in both["minADE_ci95_per_seed"])
    # the same signs are not enough: seed 2's interval contains 0
    three = agreement_over_seeds("a", "b", [0, 1, 2], per_sample, draws_for)
    assert three["verdict"] == "not resolved across seeds"
