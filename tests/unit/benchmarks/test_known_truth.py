"""benchmarks.known_truth: the training budget per model when workers share the rows and CXP reuses +clusters."""

from __future__ import annotations

import pytest

from benchmarks.known_truth import main, parse_args, per_model_s, row_config


def test_each_trained_model_gets_its_share_of_the_workers_time():
    rows = ["cvae_k6", "cuae_clusters", "cxp_cuae_clusters"]  # two trained models: CXP reuses CUAE+clusters
    one = parse_args(["--budget-min", "10"])
    two = parse_args(["--budget-min", "10", "--workers", "2"])
    assert per_model_s(one, rows) == pytest.approx(300.0)
    assert per_model_s(two, rows) == pytest.approx(600.0)


def test_a_cxp_row_needs_its_clusters_row():
    with pytest.raises(SystemExit, match="cuae_clusters"):
        main(["--rows", "cxp_cuae_clusters", "--root", "/nonexistent/never-created"])


def test_epochs_are_rounds_drawn_from_the_whole_training_split():
    cfg, _ = row_config("cuae_k6", parse_args(["--train-samples", "4000"]))
    assert (cfg.train.max_samples, cfg.train.round_samples) == (0, 4000)


def test_a_sample_view_widens_the_rows_scene_and_is_part_of_the_budget():
    from benchmarks.known_truth import budget_of
    from model.trajectory.config import COMPACT_SAMPLE

    args = parse_args(["--backbone", "compact", "--map-segments", "96", "--map-radius-m", "50",
                       "--neighbour-radius-m", "100"])
    cfg, backbone = row_config("cuae_k65", args)
    assert (cfg.sample.max_segments, cfg.sample.map_radius_m, cfg.sample.neighbour_radius_m) == (96, 50.0, 100.0)
    assert cfg.sample.max_neighbours == COMPACT_SAMPLE.max_neighbours  # only what was asked changes
    assert "max_segments 96" in backbone
    assert budget_of(args, ["cuae_k65"])["sample_view"] == {"max_segments": 96, "map_radius_m": 50.0,
                                                            "neighbour_radius_m": 100.0}
    plain = parse_args(["--backbone", "compact"])
    assert row_config("cuae_k65", plain)[0].sample == COMPACT_SAMPLE
    assert "sample_view" not in budget_of(plain, ["cuae_k65"])


def test_the_training_precision_reaches_every_row_and_the_budget():
    from benchmarks.known_truth import budget_of

    lowered = parse_args(["--backbone", "compact", "--precision", "bfloat16"])
    assert row_config("cuae_k65", lowered)[0].train.precision == "bfloat16"
    assert budget_of(lowered, ["cuae_k65"])["train_precision"] == "bfloat16"  # a stored run of another is not resumed
    plain = parse_args(["--backbone", "compact"])
    assert row_config("cuae_k65", plain)[0].train.precision == "float32"
    assert "train_precision" not in budget_of(plain, ["cuae_k65"])  # earlier runs' budgets stay as they are


def test_a_training_seed_replicate_keeps_the_data_seed_and_states_its_own():
    from benchmarks.known_truth import budget_of, train_seed

    plain = parse_args(["--seed", "12"])
    assert train_seed(plain) == 12 and "train_seed" not in budget_of(plain, ["cuae_k65"])  # earlier budgets unchanged
    same = parse_args(["--seed", "12", "--train-seed", "12"])
    assert "train_seed" not in budget_of(same, ["cuae_k65"])
    replicate = parse_args(["--seed", "12", "--train-seed", "2"])
    budget = budget_of(replicate, ["cuae_k65"])
    assert train_seed(replicate) == 2 and budget["train_seed"] == 2 and budget["seed"] == 12


def test_a_fixed_cosine_schedule_skips_the_probe_and_is_stated(tmp_path):
    from benchmarks.known_truth import budget_of, cosine_epochs, lr_words

    args = parse_args(["--lr-schedule", "cosine", "--cosine-epochs", "6"])
    schedule = cosine_epochs(None, None, tmp_path / "row", args, 240.0)  # no config, no data: no probe runs
    assert schedule == {"epochs": 6, "fixed": True, "budget_s": 240.0}
    assert (tmp_path / "row" / "cosine_schedule.json").is_file()  # kept for a resumed row, like a probed one
    budget = budget_of(args, ["cuae_k65"])
    assert budget["cosine_epochs"] == 6 and "over 6 epochs per row (fixed" in lr_words(budget)
    assert "cosine_epochs" not in budget_of(parse_args(["--lr-schedule", "cosine"]), ["cuae_k65"])
    with pytest.raises(SystemExit):
        parse_args(["--cosine-epochs", "6"])  # a constant learning rate has no schedule to fix


def _stored(budget_min: float) -> dict:
    from benchmarks.known_truth import budget_of

    budget = budget_of(parse_args(["--budget-min", str(budget_min), "--workers", "2"]), ["cvae_k6", "cuae_k6"])
    row = {"train_s": 400.0, "epochs": 8, "route_recall": 0.7, "weight_tv": 0.04, "true_nll": 5.0}
    return {"budget": budget, "rows": {"cvae_k6": row}, "run_wall_s": 1800.0, "references": {"cv": {}}}


def test_extend_keeps_the_run_and_empties_its_rows_under_a_larger_budget():
    from benchmarks.known_truth import extend_results

    new_budget = _stored(60)["budget"]
    out = extend_results(_stored(32), new_budget)
    assert out["budget"] == new_budget and out["rows"] == {}
    assert out["run_wall_s"] == 1800.0 and out["references"] == {"cv": {}}
    assert out["extended_from"] == [{"budget_min": 32.0, "run_wall_s": 1800.0, "rows": {"cvae_k6": {
        "train_s": 400.0, "epochs": 8, "route_recall": 0.7, "weight_tv": 0.04, "true_nll": 5.0}}}]


def test_extend_refuses_a_smaller_budget_or_another_setting():
    from benchmarks.known_truth import extend_results

    with pytest.raises(SystemExit, match="not larger"):
        extend_results(_stored(32), _stored(20)["budget"])
    other = {**_stored(60)["budget"], "lr": 0.01}
    with pytest.raises(SystemExit, match="lr"):
        extend_results(_stored(32), other)


def test_the_training_already_in_a_checkpoint_counts_against_the_budget(tmp_path):
    import json

    from benchmarks.known_truth import trained_seconds

    assert trained_seconds(tmp_path) == 0.0
    last = tmp_path / "checkpoints" / "last"
    last.mkdir(parents=True)
    (last / "train_state.json").write_text(json.dumps({"history": [{"epoch_s": 40.5}, {"epoch_s": 39.5}]}))
    assert trained_seconds(tmp_path) == pytest.approx(80.0)


def test_extend_without_a_stored_run_says_so(tmp_path, monkeypatch):
    import benchmarks.known_truth as kt

    monkeypatch.setattr(kt, "RESULTS_DIR", tmp_path)
    with pytest.raises(SystemExit, match="no stored run"):
        kt.main(["--quick", "--extend", "--root", str(tmp_path / "root")])


def _row(covered, eligible, tv, nll, label="row"):
    import numpy as np

    ps = {"covered": covered, "eligible": eligible, "weight_tv": tv, "true_nll_3s": nll}
    c, e = np.asarray(covered, float), np.asarray(eligible, float)
    return {"label": label, "per_sample": ps, "route_recall": c.sum() / e.sum(), "weight_tv": float(np.mean(tv)),
            "true_nll": float(np.mean(nll))}


def test_paired_differences_resolve_a_clear_gain_and_not_a_tie():
    from benchmarks.known_truth import paired_differences

    n = 200
    a = _row([1] * n, [1] * n, [0.1] * n, [2.0] * n)
    b = _row([1, 0] * (n // 2), [1] * n, [0.3] * n, [2.0 + (i % 2) * 0.2 - 0.1 for i in range(n)])
    out = paired_differences(a, b)
    assert out["route_recall"]["diff"] == pytest.approx(0.5) and out["route_recall"]["better"] is True
    assert out["weight_tv"]["diff"] == pytest.approx(-0.2) and out["weight_tv"]["better"] is True
    assert out["true_nll"]["better"] is None  # b's NLL averages to a's: the interval contains 0
    assert out["true_nll"]["ci95"][0] < 0 < out["true_nll"]["ci95"][1]
    assert paired_differences(b, a)["route_recall"]["better"] is False
    assert paired_differences(a, {"label": "no samples"}) is None
    assert "rollout_recall" not in out
    a["per_sample"]["covered_rollouts"] = [0.75] * n  # both scored against redrawn rollouts
    b["per_sample"]["covered_rollouts"] = [0.5] * n
    out = paired_differences(a, b)
    assert out["rollout_recall"]["diff"] == pytest.approx(0.25) and out["rollout_recall"]["better"] is True


def test_claims_with_per_sample_figures_count_only_resolved_metrics():
    from benchmarks.known_truth import claims

    n = 100
    good = _row([1] * n, [1] * n, [0.1] * n, [1.0] * n, "CUAE K=M=6")
    bad = _row([0] * n, [1] * n, [0.4] * n, [3.0] * n, "CVAE K=M=6")
    (line,) = claims({"cuae_k6": good, "cvae_k6": bad})
    assert line.startswith("- CUAE beats CVAE at K=M=6: holds (") and "[+1.000, +1.000]" in line
    (line,) = claims({"cuae_k6": bad, "cvae_k6": good})
    assert "does not hold (the opposite holds)" in line
    for row, share in ((good, 0.2), (bad, 0.9)):  # a rollout recall does not enter the three-metric verdict
        row["per_sample"]["covered_rollouts"] = [share] * n
    (line,) = claims({"cuae_k6": good, "cvae_k6": bad})
    assert line.startswith("- CUAE beats CVAE at K=M=6: holds (") and "rollout" not in line


def test_a_cosine_run_states_its_schedule_and_cannot_be_extended():
    from benchmarks.known_truth import budget_of, extend_results

    args = parse_args(["--budget-min", "60", "--workers", "2", "--lr-schedule", "cosine", "--lr-min", "2e-5"])
    budget = budget_of(args, ["cvae_k6", "cuae_k6"])
    assert budget["lr_schedule"] == "cosine" and budget["lr_min"] == 2e-5
    assert "lr_min" not in budget_of(parse_args([]), ["cvae_k6"])  # a constant run's budget is as before
    stored = {"budget": {**budget, "training_wall_min_all_rows": 30.0, "training_wall_s_per_row": 900.0}, "rows": {}}
    with pytest.raises(SystemExit, match="cosine"):
        extend_results(stored, budget)


def test_a_rows_cosine_schedule_is_kept_once_measured_and_decays_to_lr_min(tmp_path):
    import json

    from benchmarks.known_truth import cosine_epochs, with_cosine

    (tmp_path / "cosine_schedule.json").write_text(json.dumps({"epochs": 4, "probe_samples_per_s": 50.0}))
    args = parse_args(["--lr", "1e-3"])
    cfg, _ = row_config("cuae_k6", args)
    schedule = cosine_epochs(cfg, None, tmp_path, args, 100.0)  # stored: no probe run (no data needed)
    assert schedule["epochs"] == 4
    cfg = with_cosine(cfg, schedule["epochs"], 1e-5)
    # the trainer's cosine schedule itself is tested in tests/unit/trajectory/test_train.py
    assert (cfg.train.schedule, cfg.train.epochs, cfg.train.lr, cfg.train.lr_min) == ("cosine", 4, 1e-3, 1e-5)


def test_a_cxp_row_takes_the_cosine_schedule_its_shared_model_was_trained_under():
    from benchmarks.known_truth import shared_model_config, with_cosine

    args = parse_args(["--lr-schedule", "cosine", "--lr-min", "1e-5"])
    trained = with_cosine(row_config("cuae_clusters", args)[0], 15, 1e-5)
    cxp = shared_model_config(row_config("cxp_cuae_clusters", args)[0], {"cosine_schedule": {"epochs": 15}}, args)
    assert cxp.train == trained.train and cxp.name == "cxp_cuae_clusters"
    constant = row_config("cxp_cuae_clusters", parse_args([]))[0]
    assert shared_model_config(constant, {"cosine_schedule": None}, parse_args([])) is constant


def test_wall_time_adds_up_over_parts(tmp_path):
    import json

    from benchmarks.known_truth import add_wall_time

    path = tmp_path / "kt.json"
    path.write_text(json.dumps({"rows": {}}))
    add_wall_time(path, tmp_path, "run_wall_s", 60.0)  # e.g. a part that failed
    add_wall_time(path, tmp_path, "run_wall_s", 30.0)
    assert json.loads(path.read_text())["run_wall_s"] == pytest.approx(90.0)


def test_two_runs_compare_row_by_row_on_the_same_test_samples_only():
    from benchmarks.known_truth import compare_runs, comparison_lines

    n = 100
    data = {"test_files": ["t.csv"]}
    new = {"test_count": n, "data": data, "rows": {"cuae_k6": _row([1] * n, [1] * n, [0.1] * n, [1.0] * n, "CUAE")}}
    old = {"test_count": n, "data": data, "budget": {"lr_schedule": "constant"},
           "rows": {"cuae_k6": _row([0] * n, [1] * n, [0.1] * n, [1.0] * n, "CUAE")}}
    vs = compare_runs(new, old)
    assert vs["rows"]["cuae_k6"]["route_recall"]["diff"] == pytest.approx(1.0)
    assert vs["rows"]["cuae_k6"]["route_recall"]["better"] is True and vs["budget"]["lr_schedule"] == "constant"
    lines = comparison_lines({**new, "vs": {"old_run": vs}})
    assert any(line.startswith("| CUAE | +1.000 [+1.000, +1.000] better |") for line in lines)
    with pytest.raises(SystemExit, match="different test samples"):
        compare_runs(new, {**old, "test_count": n + 1})


def test_a_rescore_empties_the_rows_and_drops_references_and_comparisons():
    from benchmarks.known_truth import comparison_lines, rescore_results

    stored = {**_stored(60), "vs": {"other": {"rows": {"cvae_k6": None}}}}
    out = rescore_results(stored, stored["budget"])
    assert out["rows"] == {} and "references" not in out and "vs" not in out and out["run_wall_s"] == 1800.0
    assert comparison_lines({"rows": {}, "vs": {"other": {"rows": {"cvae_k6": {"route_recall": {}}}}}})[-1] == \
        "|---|---|---|---|"  # a row not scored (yet) is left out


def test_a_rescored_row_keeps_the_wall_time_of_the_run_that_trained_it():
    from benchmarks.known_truth import rescore_results

    stored = _stored(60)
    stored["rows"]["cvae_k6"]["row_wall_s"] = 640.0
    stored["wall_s"] = 640.0
    out = rescore_results(stored, stored["budget"])
    assert out["trained_row_wall_s"] == {"cvae_k6": 640.0} and out["wall_s"] == 640.0
    out["rows"]["cvae_k6"] = {**stored["rows"]["cvae_k6"], "row_wall_s": 640.0, "rescore_s": 9.0}
    again = rescore_results(out, stored["budget"])  # a second rescore still knows the training time
    assert again["trained_row_wall_s"] == {"cvae_k6": 640.0}


def test_validation_without_a_known_truth_cache_says_so(tmp_path, monkeypatch):
    import benchmarks.known_truth as kt

    monkeypatch.setattr(kt, "RESULTS_DIR", tmp_path)
    with pytest.raises(SystemExit, match="no known-truth cache"):
        kt.main(["--quick", "--validate-on", str(tmp_path / "elsewhere"), "--root", str(tmp_path / "root")])


def test_validation_rows_pair_with_the_same_rows_of_another_runs_validation():
    from benchmarks.known_truth import compare_validation

    n = 100
    ours = {"rows": {"cuae_k65": _row([1] * n, [1] * n, [0.1] * n, [2.0] * n)}}
    theirs = {"validation": {"sim13": {"rows": {"cuae_k65": _row([1, 0] * (n // 2), [1] * n, [0.1] * n,
                                                                  [2.0] * n)}}}}
    out = compare_validation(ours, theirs, "sim13")
    assert out["cuae_k65"]["route_recall"]["diff"] == pytest.approx(0.5)
    assert out["cuae_k65"]["route_recall"]["better"] is True
    with pytest.raises(SystemExit, match="no validation on sim14"):
        compare_validation(ours, theirs, "sim14")


def test_data_only_simulates_and_caches_a_root_and_trains_nothing(tmp_path, monkeypatch, capsys):
    import json

    import benchmarks.known_truth as kt

    monkeypatch.setattr(kt, "RESULTS_DIR", tmp_path / "results")
    assert kt.main(["--quick", "--data-only", "--seed", "13", "--root", str(tmp_path / "val")]) == 0
    root = tmp_path / "val_quick"  # --quick keeps its own root
    assert (root / "cache" / "manifest.json").is_file() and not (root / "runs").exists()
    assert not (tmp_path / "results").exists()
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["cache_counts"]["by_split"]["val"] > 0


def _simulated_root(root, seed, files=2):
    """A stand-in known-truth root: `files` recordings of one scenario, the last one forked (alternatives)."""
    import json

    folder = root / "data" / "train" / "Sim_Merge"
    folder.mkdir(parents=True)
    for n in range(files):
        (folder / f"vehicle_tracks_{n:03d}.csv").write_text(f"seed {seed} file {n}\n")
        (folder / f"vehicle_tracks_{n:03d}_routes.json").write_text("{}")
    (folder / f"vehicle_tracks_{files - 1:03d}_alternatives.npz").write_bytes(b"")
    info = {"seed": seed, "minutes": 2.0, "scenarios": {"merge": {}},
            "arguments": {"minutes": 2.0, "seed": seed, "scenarios": ["merge"]}}
    (root / "data" / "simulate.json").write_text(json.dumps(info))
    return info


def test_extra_training_recordings_join_the_training_split_but_not_their_forked_ones(tmp_path):
    from benchmarks.known_truth import add_extra_training

    summary = _simulated_root(tmp_path / "main", 12)
    _simulated_root(tmp_path / "more", 14, files=3)
    out = add_extra_training(tmp_path / "main" / "data", [tmp_path / "more"], summary, seed=12)
    folder = tmp_path / "main" / "data" / "train" / "Sim_Merge"
    assert sorted(p.name for p in folder.glob("*.csv")) == [
        "vehicle_tracks_000.csv", "vehicle_tracks_001.csv", "vehicle_tracks_1000.csv", "vehicle_tracks_1001.csv"]
    assert (folder / "vehicle_tracks_1001.csv").read_text() == "seed 14 file 1\n"
    assert (folder / "vehicle_tracks_1001_routes.json").is_file()  # the route sidecar travels with its recording
    assert not (folder / "vehicle_tracks_1002.csv").exists()  # the other root's forked test recording stays out
    assert out["extra_train"] == [{"root": "more", "seed": 14, "minutes": 2.0, "recordings": 2}]
    assert out["arguments"]["extra_train"] == [{"root": "more", "seed": 14}] and out["arguments"]["seed"] == 12


def test_extra_training_refuses_a_repeated_seed_or_other_scenarios(tmp_path):
    import json

    from benchmarks.known_truth import add_extra_training

    summary = _simulated_root(tmp_path / "main", 12)
    _simulated_root(tmp_path / "same", 12)
    with pytest.raises(SystemExit, match="seed 12 is already"):
        add_extra_training(tmp_path / "main" / "data", [tmp_path / "same"], summary, seed=12)
    other = tmp_path / "other"
    info = _simulated_root(other, 15)
    (other / "data" / "simulate.json").write_text(json.dumps({**info, "scenarios": {"intersection": {}}}))
    with pytest.raises(SystemExit, match="scenarios"):
        add_extra_training(tmp_path / "main" / "data", [other], summary, seed=12)
    with pytest.raises(SystemExit, match="no data/simulate.json"):
        add_extra_training(tmp_path / "main" / "data", [tmp_path / "missing"], summary, seed=12)


def test_validation_refuses_a_root_simulated_with_the_runs_own_seed(tmp_path, monkeypatch):
    import json

    import benchmarks.known_truth as kt

    monkeypatch.setattr(kt, "RESULTS_DIR", tmp_path)
    same = tmp_path / "same"
    (same / "cache").mkdir(parents=True)
    (same / "cache" / "manifest.json").write_text("{}")
    (same / "data").mkdir()
    (same / "data" / "simulate.json").write_text(json.dumps({"seed": 12}))
    with pytest.raises(SystemExit, match="own --seed 12"):
        kt.main(["--quick", "--seed", "12", "--validate-on", str(same), "--root", str(tmp_path / "root")])


def test_claims_without_a_pair_of_rows_say_so():
    from benchmarks.known_truth import claims

    (line,) = claims({"cuae_k65": {"route_recall": 0.9, "weight_tv": 0.03, "true_nll": 4.0, "label": "CUAE K=M=65"}})
    assert line.startswith("None checked") and "cuae_k65" in line


def test_validation_table_shows_the_multimodal_recall_and_the_probability_bands():
    from benchmarks.known_truth import validation_lines

    row = {"count": 404, "route_recall": 0.89, "weight_tv": 0.03, "true_nll": 3.7,
           "multimodal": {"count": 40, "route_recall": 0.6},
           "recall_by_route_prob": {"p in [0.1, 0.3)": {"route_recall": 0.5, "routes": 17},
                                    "p in [0.6, 1]": {"route_recall": 0.93, "routes": 378}}}
    results = {"rows": {"cuae_k65": {"label": "CUAE K=M=65"}}, "validation": {"val13": {"rows": {"cuae_k65": row}}}}
    line = next(x for x in validation_lines(results) if x.startswith("| CUAE"))
    assert "| 0.600 (40) |" in line and "p in [0.1, 0.3) 0.500 / p in [0.6, 1] 0.930" in line
    del row["multimodal"], row["recall_by_route_prob"]  # a run scored before they existed
    line = next(x for x in validation_lines(results) if x.startswith("| CUAE"))
    assert line.endswith("| - (-) | - |")


def test_the_rollout_table_appears_only_for_a_run_scored_against_redrawn_rollouts():
    from benchmarks.known_truth import rollout_lines

    row = {"label": "CUAE K=M=65", "route_recall": 0.88, "true_nll": 4.5, "multimodal": {}}
    results = {"rows": {"cuae_k65": row}, "references": {}, "data": {"simulate": {"redraws": 8}}}
    assert rollout_lines(results) == []  # scored before --redraws existed
    row.update(rollout_recall=0.71, true_nll_rollouts=5.2, multimodal={"rollout_recall": 0.5})
    lines = rollout_lines(results)
    assert "(8 redrawn rollouts per route)" in lines[1]
    assert lines[-1] == "| CUAE K=M=65 | 0.880 | 0.710 | 4.500 | 5.200 | 0.500 |"


def test_the_miss_table_appears_only_for_rows_scored_with_miss_causes():
    from benchmarks.known_truth import miss_cause_lines

    row = {"label": "CUAE K=M=65", "route_recall": 0.88}
    results = {"rows": {"cuae_k65": row}, "references": {}}
    assert miss_cause_lines(results) == []  # scored before the causes existed
    row["misses"] = {"eligible": 100, "count": {"off_route": 4, "behind": 6, "ahead": 1, "lateral": 1},
                     "share": {"off_route": 0.04, "behind": 0.06, "ahead": 0.01, "lateral": 0.01},
                     "lengthwise_mean_along_m": 2.75}
    expected = "| CUAE K=M=65 | 0.120 | 0.040 (4) | 0.060 (6) | 0.010 (1) | 0.010 (1) | 2.750 |"
    assert miss_cause_lines(results)[-1] == expected


def test_the_comparison_table_gains_a_rollout_column_when_both_runs_have_rollouts():
    from benchmarks.known_truth import comparison_lines

    d = {"diff": 0.01, "ci95": [-0.02, 0.04], "better": None}
    results = {"rows": {"cuae_k65": {"label": "CUAE K=M=65"}},
               "vs": {"old": {"rows": {"cuae_k65": {"route_recall": d, "weight_tv": d, "true_nll": d}}}}}
    assert comparison_lines(results)[3].count("[95 % CI]") == 3
    results["vs"]["old"]["rows"]["cuae_k65"]["rollout_recall"] = {**d, "better": True}
    lines = comparison_lines(results)
    assert lines[3].endswith("| rollout recall [95 % CI] |")
    assert lines[-1].endswith("| +0.010 [-0.020, +0.040] better |")


def test_the_validation_table_shows_rollout_figures_where_the_root_has_them():
    from benchmarks.known_truth import validation_lines

    row = {"count": 404, "route_recall": 0.89, "weight_tv": 0.03, "true_nll": 3.7, "rollout_recall": 0.85,
           "true_nll_rollouts": 4.4}
    d = {"diff": -0.08, "ci95": [-0.11, -0.05], "better": False}
    results = {"rows": {"cuae_k65": {"label": "CUAE K=M=65"}},
               "validation": {"val13": {"rows": {"cuae_k65": row},
                                        "vs": {"old": {"cuae_k65": {"route_recall": d, "rollout_recall": d}}}}}}
    lines = validation_lines(results)
    assert next(x for x in lines if x.startswith("| CUAE")).endswith("| 0.850 | 4.400 |")
    assert lines[-1].endswith("route recall -0.080 [-0.110, -0.050], rollout recall -0.080 [-0.110, -0.050].")


def test_validation_refuses_a_root_whose_recordings_were_added_to_training(tmp_path, monkeypatch):
    import json

    import benchmarks.known_truth as kt

    monkeypatch.setattr(kt, "RESULTS_DIR", tmp_path)
    root = tmp_path / "root_quick"  # --quick appends _quick to --root
    (root / "data").mkdir(parents=True)
    (root / "data" / "simulate.json").write_text(json.dumps({"seed": 12, "extra_train": [{"root": "r14", "seed": 14}]}))
    val = tmp_path / "r14"
    (val / "cache").mkdir(parents=True)
    (val / "cache" / "manifest.json").write_text("{}")
    (val / "data").mkdir()
    (val / "data" / "simulate.json").write_text(json.dumps({"seed": 14}))
    assert kt.extra_training_seeds(root / "data" / "simulate.json") == {14: "r14"}
    with pytest.raises(SystemExit, match="seed 14, whose recordings were added .*--extra-train r14"):
        kt.main(["--quick", "--seed", "12", "--validate-on", str(val), "--root", str(tmp_path / "root")])


def test_a_training_sigma_spread_sets_the_sigma_rows_lambda_and_is_part_of_the_budget():
    from benchmarks.known_truth import budget_of

    wide = parse_args(["--backbone", "compact", "--train-sigma-spread", "12"])
    cfg, backbone = row_config("cuae_k65", wide)
    assert cfg.sampling.sigma_lambda == pytest.approx(144 - cfg.latent.dim) and "sigma spread 12" in backbone
    assert row_config("cvae_k65", wide)[0].sampling.sigma_lambda == row_config("cvae_k65", parse_args([]))[
        0].sampling.sigma_lambda  # random sampling has no sigma points
    assert budget_of(wide, ["cuae_k65"])["train_sigma_spread"] == 12.0
    assert "train_sigma_spread" not in budget_of(parse_args([]), ["cuae_k65"])  # earlier budgets unchanged
    for bad in ("0", "-3", "nan"):
        with pytest.raises(SystemExit):
            parse_args(["--train-sigma-spread", bad])
