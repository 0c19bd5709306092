"""benchmarks.celeba_table: what a budget change keeps, and the feature-cache tags of refitted XP/CXP rows."""

from __future__ import annotations

from dataclasses import asdict, replace

from benchmarks.celeba_table import BUDGETS, reconcile_state, sample_tag


def test_a_refit_setting_keeps_the_trained_models_and_drops_every_row():
    budget = asdict(BUDGETS["full"])
    state = {"budget": budget, "rows": {"CVAE": {"model": "cvae"}}, "timings": {"load_data_s": 3.0},
             "models": {"cvae": {"batches": 10, "fid_recon_cvae": 111.5, "expost": {"encodings": "samples"}}}}
    assert reconcile_state(state, budget) is state
    changed = reconcile_state(state, asdict(replace(BUDGETS["full"], expost_encodings="samples", cxp_max_iter=30)))
    assert changed["rows"] == {} and changed["models"]["cvae"] == {"batches": 10, "expost": {"encodings": "samples"}}
    retrain = reconcile_state(state, asdict(replace(BUDGETS["full"], width=0.5)))
    assert retrain["models"] == {}


def test_xp_and_cxp_features_are_cached_per_refit_and_prior_rows_per_model():
    means = {"batches": 4425, "expost": {"encodings": "means", "max_iter": 30}}
    longer = {"batches": 4425, "expost": {"encodings": "means", "max_iter": 100}}
    assert sample_tag("CUAE", "prior", means) == sample_tag("CUAE", "prior", longer) == "samples_CUAE_b4425"
    assert sample_tag("XP-CUAE", "xp", means) != sample_tag("XP-CUAE", "xp", longer)
    assert sample_tag("XP-CUAE", "xp", means) == sample_tag("XP-CUAE", "xp", dict(means))
    assert sample_tag("XP-CUAE", "xp", {"batches": 7}) == "samples_XP-CUAE_b7"  # nothing refitted yet


def test_a_schedule_override_reaches_the_models_the_child_and_the_state(tmp_path):
    from benchmarks.celeba_table import Table, model_config, override_flags

    overrides = {"lr_schedule": "cosine", "train_seconds_cap": 90.0}
    table = Table("quick", "unused", tmp_path, **overrides)
    cfg = model_config(table.budget, "cuae", "unused")
    assert (cfg.lr_schedule, cfg.seconds_budget, cfg.lr_min) == ("cosine", 90.0, table.budget.lr_min)
    assert override_flags(overrides) == ["--lr-schedule", "cosine", "--train-seconds", "90.0"]
    # a stored run of the other schedule is a training change: nothing of it is kept
    stored = {"budget": asdict(BUDGETS["quick"]), "models": {"cuae": {"batches": 4}}, "rows": {}, "timings": {}}
    assert reconcile_state(stored, asdict(table.budget))["models"] == {}
