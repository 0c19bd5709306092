import csv
import dataclasses
import math

import numpy as np
import pytest
import torch

from model.trajectory.bundle import load_bundle
from model.trajectory.config import get_variant
from model.trajectory.train import (
    TrainOptions,
    effective_config,
    make_optimizer,
    train,
    training_indices,
    warm_start,
)

from .conftest import SyntheticSplit


def _opts(**kw) -> TrainOptions:
    return TrainOptions(progress=False, val_samples=16, device="cpu", **kw)


def test_schedule_halves_the_rate_at_the_paper_epochs():
    cfg = get_variant("cvae_k6")
    model = torch.nn.Linear(2, 2)
    opt, sched = make_optimizer(model, cfg)
    rates = []
    for _ in range(30):
        rates.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert rates[8] == 1e-4 and rates[9] == 5e-5  # epoch 10 (1-based) runs at half the rate
    assert rates[14] == 2.5e-5 and rates[24] == pytest.approx(6.25e-6)


def test_training_reduces_the_loss_and_writes_checkpoints_logs_and_bundle(tmp_path):
    cfg = get_variant("tiny")
    res = train(cfg, SyntheticSplit(64, 0), SyntheticSplit(16, 1), tmp_path, _opts(epochs=3))
    losses = [h["loss"] for h in res.history]
    assert losses[-1] < losses[0]
    assert (tmp_path / "checkpoints" / "last" / "train_state.json").is_file()
    assert (tmp_path / "checkpoints" / "best" / "manifest.json").is_file()
    with open(tmp_path / "log.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3] and {"rec", "kl", "grad_norm", "val_minADE"} <= set(rows[0])
    pred = load_bundle(res.bundle)
    assert pred.info["variant"] == "tiny" and res.samples_per_s > 0 and math.isfinite(float(rows[-1]["val_minADE"]))


@pytest.mark.parametrize("variant", ["tiny", "tiny_cvae"])  # sigma points "all" / random latent draws
def test_resume_continues_exactly_where_it_stopped(tmp_path, variant):
    cfg = get_variant(variant)  # each epoch's draws are seeded by (seed, rank, epoch): a resumed run draws the same
    ds = SyntheticSplit(48, 2)
    full = train(cfg, ds, None, tmp_path / "a", _opts(epochs=2))
    train(cfg, ds, None, tmp_path / "b", _opts(epochs=1))
    resumed = train(cfg, ds, None, tmp_path / "b", _opts(epochs=2, resume=True))
    assert [h["epoch"] for h in resumed.history] == [1, 2]
    a, b = load_bundle(full.bundle).model.state_dict(), load_bundle(resumed.bundle).model.state_dict()
    for k in a:
        assert torch.allclose(a[k], b[k], atol=1e-6), k


def test_resume_refuses_another_config(tmp_path):
    ds = SyntheticSplit(16, 3)
    train(get_variant("tiny"), ds, None, tmp_path, _opts(epochs=1))
    with pytest.raises(ValueError, match="different config"):
        train(get_variant("tiny_cvae"), ds, None, tmp_path, _opts(epochs=1, resume=True))


def test_resume_may_change_the_patience_and_inference_settings_but_not_the_lr(tmp_path):
    import dataclasses

    ds = SyntheticSplit(16, 3)
    cfg = get_variant("tiny")
    train(cfg, ds, None, tmp_path, _opts(epochs=1))
    patient = cfg.replace(train=dataclasses.replace(cfg.train, plateau_patience=7),
                          inference=dataclasses.replace(cfg.inference, weight_temperature=2.0),
                          sampling=dataclasses.replace(cfg.sampling, infer_heuristic="top_variance_pairs"))
    assert len(train(patient, ds, None, tmp_path, _opts(epochs=2, resume=True)).history) == 2
    other_lr = cfg.replace(train=dataclasses.replace(cfg.train, lr=cfg.train.lr / 2))
    with pytest.raises(ValueError, match="different config"):
        train(other_lr, ds, None, tmp_path, _opts(epochs=3, resume=True))


def test_overrides_and_subsets_are_deterministic():
    cfg = effective_config(get_variant("tiny"), TrainOptions(epochs=7, max_samples=5, batch_size=3))
    assert (cfg.train.epochs, cfg.train.max_samples, cfg.train.batch_size) == (7, 5, 3)
    a, b = training_indices(100, 10, 0), training_indices(100, 10, 0)
    assert np.array_equal(a, b) and len(np.unique(a)) == 10
    assert np.array_equal(training_indices(5, 0, 0), np.arange(5))


@pytest.mark.parametrize("name", ["tiny_cvae", "tiny_gmm"])
def test_other_losses_train(tmp_path, name):
    res = train(get_variant(name), SyntheticSplit(32, 4), None, tmp_path, _opts(epochs=1))
    assert math.isfinite(res.history[-1]["loss"])


def test_cosine_schedule_runs_from_lr_to_lr_min_over_the_epochs():
    cfg = get_variant("tiny")
    cfg = cfg.replace(train=dataclasses.replace(cfg.train, schedule="cosine", epochs=4, lr=1e-3, lr_min=1e-5))
    opt, sched = make_optimizer(torch.nn.Linear(2, 2), cfg)
    rates = []
    for _ in range(5):
        rates.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert rates[0] == pytest.approx(1e-3) and rates[4] == pytest.approx(1e-5)
    assert rates[2] == pytest.approx((1e-3 + 1e-5) / 2) and rates[1] > rates[2] > rates[3]


def test_a_cosine_run_may_not_resume_with_another_length(tmp_path):
    cfg = get_variant("tiny")
    cfg = cfg.replace(train=dataclasses.replace(cfg.train, schedule="cosine", epochs=2))
    ds = SyntheticSplit(32, 5)
    train(cfg, ds, None, tmp_path, _opts())
    longer = cfg.replace(train=dataclasses.replace(cfg.train, epochs=3))
    with pytest.raises(ValueError, match="different config"):
        train(longer, ds, None, tmp_path, _opts(resume=True))


def test_warm_start_takes_the_weights_and_refuses_another_architecture(tmp_path):
    cfg = get_variant("tiny")
    ds = SyntheticSplit(32, 6)
    first = train(cfg, ds, None, tmp_path / "a", _opts(epochs=1))
    warm = cfg.replace(train=dataclasses.replace(cfg.train, schedule="cosine", epochs=1, lr=1e-4))
    model = warm_start(warm, first.bundle)
    ref = load_bundle(first.bundle).model
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), ref.state_dict().values(), strict=True))
    res = train(warm, ds, None, tmp_path / "b", _opts(init_from=str(first.bundle)))
    assert len(res.history) == 1 and res.history[0]["lr"] == pytest.approx(0.0)  # stepped to lr_min after epoch 1
    other = get_variant("tiny_cvae")
    with pytest.raises(ValueError, match="another architecture"):
        warm_start(other, first.bundle)
