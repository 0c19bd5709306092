"""Attribute classifier and the faithfulness score on the digits set (colour attributes are easy to see)."""

from __future__ import annotations

import pytest
import torch

from model.image.classifier import ClassifierConfig, faithfulness, train_classifier
from model.image.digits import load_digits_set


@pytest.mark.slow
def test_classifier_beats_the_majority_floor():
    train, valid = load_digits_set("train", max_samples=384), load_digits_set("valid")
    clf = train_classifier(train.images, train.attrs, ClassifierConfig(channels=(8, 16, 32, 32), epochs=3, lr=3e-3))
    score = faithfulness(clf, valid.images, valid.attrs)
    majority = torch.maximum(valid.attrs.mean(0), 1 - valid.attrs.mean(0))
    colour = slice(34, 40)
    assert score["per_attribute"][34:40] > majority[colour].tolist()  # lexicographic: first colour bit
    assert sum(score["per_attribute"][34:40]) / 6 > float(majority[colour].mean()) + 0.05
    assert len(score["per_attribute"]) == 40
    with pytest.raises(ValueError, match="attribute vectors"):
        faithfulness(clf, valid.images[:3], valid.attrs[:2])
