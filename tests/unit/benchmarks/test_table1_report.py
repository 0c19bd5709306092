"""benchmarks.table1_report: a bundle is scored under its row's current inference rule; the round budget used."""

from __future__ import annotations

import dataclasses
import json
from types import SimpleNamespace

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
