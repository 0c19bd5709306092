"""The packaged digits image set: shapes, binary attributes derived from labels and features, determinism."""

from __future__ import annotations

import torch
from sklearn.datasets import load_digits

from model.image.digits import DIGIT_ATTRIBUTES, N_TRAIN, load_digits_set


def test_digits_set():
    train, valid = load_digits_set("train"), load_digits_set("valid")
    assert train.images.shape == (N_TRAIN, 3, 64, 64) and train.images.dtype == torch.uint8
    assert len(valid) == 1797 - N_TRAIN and train.attrs.shape[1] == 40 == len(DIGIT_ATTRIBUTES)
    assert set(train.attrs.unique().tolist()) == {0.0, 1.0}
    labels = torch.from_numpy(load_digits().target[:N_TRAIN])
    assert torch.equal(train.attrs[:, :10].argmax(1), labels) and (train.attrs[:, :10].sum(1) == 1).all()
    assert torch.equal(load_digits_set("train", max_samples=10).images, train.images[:10])
    # the colour attributes are visible: foreground red bit on -> brighter red channel at the ink
    ink = train.images.float().amax(dim=(1,)) > 128
    red = train.images[:, 0].float()
    on, off = train.attrs[:, 34] == 1, train.attrs[:, 34] == 0
    assert (red * ink)[on].sum() / ink[on].sum() > (red * ink)[off].sum() / ink[off].sum()
