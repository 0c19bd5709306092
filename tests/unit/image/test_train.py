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
