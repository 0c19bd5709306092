"""Training: deterministic for a seed, resumable from its checkpoint with the same result as an unbroken run."""

from __future__ import annotations

import torch

from model.image.configs import get_config
from model.image.digits import load_digits_set
from model.image.train import train


def cfg(epochs: int):
    c = get_config("image_digits_cuae")
    c.epochs, c.batch_size, c.seed = epochs, 8, 3
    return c


def test_resume_matches_an_unbroken_run(tmp_path):
    data = load_digits_set("train", max_samples=16)
    full = train(cfg(2), data)
    train(cfg(1), data, out_dir=tmp_path)  # stops after epoch 1, checkpoint written
    resumed = train(cfg(2), data, out_dir=tmp_path, resume=True)
    assert resumed.epoch == 2 and len(resumed.history) == 2
    for (k, a), b in zip(full.model.state_dict().items(), resumed.model.state_dict().values(), strict=True):
        assert torch.allclose(a.float(), b.float(), atol=1e-6), k
    assert full.history[-1]["loss"] == resumed.history[-1]["loss"]


def test_a_budget_that_ends_inside_the_first_epoch_counts_the_images_seen(tmp_path):
    from model.checkpoint import read_manifest
    from model.image.train import write_bundle

    data = load_digits_set("train", max_samples=32)
    c = cfg(3)
    c.seconds_budget = 0.0  # out of time after the first step
    state = train(c, data)
    assert state.epoch == 0 and state.batch_in_epoch == 1
    info = read_manifest(write_bundle(tmp_path / "bundle", state, c, data)).get("extra", {})
    assert info["epochs"] == 0 and info["images_seen"] == 8


def test_the_cosine_schedule_falls_from_lr_to_lr_min_over_the_budget():
    from model.image.train import budget_progress, cosine_lr

    c = cfg(2)
    c.lr_schedule, c.lr_min = "cosine", 1e-4
    assert cosine_lr(c, 0.0) == c.lr and abs(cosine_lr(c, 1.0) - c.lr_min) < 1e-12
    assert abs(cosine_lr(c, 0.5) - (c.lr + c.lr_min) / 2) < 1e-12
    assert budget_progress(c, 0.0, 5, 10) == 0.25  # 5 of 2 x 10 batches, no time budget
    c.seconds_budget = 100.0
    assert budget_progress(c, 50.0, 5, 10) == 0.5  # the time share binds first
    assert budget_progress(c, 500.0, 5, 10) == 1.0


def test_a_cosine_run_sets_each_steps_lr_and_resumes_like_an_unbroken_run(tmp_path):
    from model.image.train import cosine_lr

    def cosine(epochs: int):
        c = cfg(epochs)
        c.lr_schedule, c.lr_min, c.epochs = "cosine", 1e-4, 2  # the schedule spans 2 epochs either way
        return c

    data = load_digits_set("train", max_samples=16)  # 2 batches of 8 per epoch
    full = train(cosine(2), data)
    # each epoch's recorded lr is its last step's: progress (epoch * 2 + 1) / 4
    assert [h["lr"] for h in full.history] == [cosine_lr(cosine(2), p) for p in (1 / 4, 3 / 4)]
    stopped = cosine(2)
    stopped.seconds_budget = 0.0  # out of time after the first step (a zero budget leaves the batch share)
    assert train(stopped, data, out_dir=tmp_path).batch_in_epoch == 1
    resumed = train(cosine(2), data, out_dir=tmp_path, resume=True)
    assert [h["lr"] for h in resumed.history] == [h["lr"] for h in full.history]
    for (k, a), b in zip(full.model.state_dict().items(), resumed.model.state_dict().values(), strict=True):
        assert torch.allclose(a.float(), b.float(), atol=1e-6), k


def test_the_config_refuses_an_unknown_schedule_and_an_lr_min_above_lr():
    import pytest

    from model.image.configs import TrainConfig

    with pytest.raises(ValueError, match="lr_schedule"):
        TrainConfig(name="x", lr_schedule="step")
    with pytest.raises(ValueError, match="lr_min"):
        TrainConfig(name="x", lr=1e-3, lr_min=1e-2)
