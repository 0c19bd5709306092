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
