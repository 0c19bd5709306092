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


def test_balanced_accuracy_hand_cases():
    from model.image.classifier import balanced_accuracy

    requested = torch.tensor([[1.0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 0, 1]])
    always_no = torch.zeros(4, 3)
    perfect = requested.clone()
    one_hit = torch.tensor([[1.0, 0, 0], [1, 0, 1], [0, 0, 0], [0, 0, 0]])
    # a constant "no" scores 0.5 although its plain accuracy on column 0 is 0.75
    assert balanced_accuracy(always_no, requested)[0] == pytest.approx(0.5)
    assert balanced_accuracy(perfect, requested)[0] == pytest.approx(1.0)
    assert balanced_accuracy(one_hit, requested)[0] == pytest.approx((1.0 + 2 / 3) / 2)
    # columns that request a single class have no balanced accuracy
    assert balanced_accuracy(perfect, requested)[1] is None
    assert balanced_accuracy(perfect, requested)[2] is None


def test_auc_hand_cases():
    from model.image.classifier import auc

    requested = torch.tensor([[1.0], [1.0], [0.0], [0.0]])
    assert auc(torch.tensor([[3.0], [2.0], [1.0], [0.0]]), requested)[0] == pytest.approx(1.0)
    assert auc(torch.tensor([[0.0], [1.0], [2.0], [3.0]]), requested)[0] == pytest.approx(0.0)
    assert auc(torch.ones(4, 1), requested)[0] == pytest.approx(0.5)  # ties count half
    # pos {2, 0}, neg {1, -1}: pairs won 2-1 yes, 2-(-1) yes, 0-1 no, 0-(-1) yes -> 3/4
    assert auc(torch.tensor([[2.0], [0.0], [1.0], [-1.0]]), requested)[0] == pytest.approx(0.75)
    assert auc(torch.ones(2, 1), torch.ones(2, 1))[0] is None


class _FixedLogits(torch.nn.Module):
    """A stand-in classifier: the logit of each attribute is +1 where the image's red channel mean > 0.5."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        on = (x[:, 0].mean(dim=(1, 2)) > 0.5).float()[:, None]
        return (on * 2 - 1).expand(-1, 2).contiguous()


def test_faithfulness_reports_named_attributes():
    images = torch.zeros(4, 3, 8, 8)
    images[:2, 0] = 1.0  # the first two images are red
    requested = torch.tensor([[1.0, 1], [1, 0], [0, 1], [0, 0]])
    score = faithfulness(_FixedLogits(), images, requested, names=["Red", "Other"], report=["Red"])
    assert score["attributes"]["Red"] == {"accuracy": 1.0, "balanced_accuracy": 1.0, "auc": 1.0, "n_requested": 2}
    assert "Other" not in score["attributes"]
    assert score["mean_balanced_accuracy"] == pytest.approx((1.0 + 0.5) / 2)
    with pytest.raises(ValueError, match="unknown attributes"):
        faithfulness(_FixedLogits(), images, requested, names=["Red", "Other"], report=["Blue"])
