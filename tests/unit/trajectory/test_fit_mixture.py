"""fit_bundle_mixture: the pairing is a config choice, overridable and recorded in the bundle."""

import numpy as np
import pytest
import torch

from model.trajectory.bundle import init_model, load_model, save_bundle
from model.trajectory.config import get_variant
from model.trajectory.fit_mixture import fit_bundle_mixture
from model.trajectory.synthetic import synthetic_batch

from .conftest import SMALL


class _DS:
    def __init__(self, b):
        self.b = b

    def __len__(self):
        return self.b.batch_size

    def get_batch(self, idx):
        return self.b.index(torch.as_tensor(np.asarray(idx)))


def test_fit_records_the_pairing_and_refuses_unknown_ones(tmp_path):
    ds = _DS(synthetic_batch(8, torch.Generator().manual_seed(0), SMALL))
    path = save_bundle(tmp_path / "cxp", init_model(get_variant("tiny_cxp"), 0))
    assert get_variant("tiny_cxp").inference.cxp_pairing == "independent"
    summary = fit_bundle_mixture(path, ds, max_iter=3, pairing="permutations", n_permutations=50)
    assert summary["pairing"] == "permutations" and summary["permutations"] == 50 and summary["pairs"] == 8 * 17
    model, *_ = load_model(path)
    assert model.cfg.inference.cxp_pairing == "permutations" and model.cfg.inference.cxp_permutations == 50
    with pytest.raises(ValueError, match="cxp_pairing"):
        fit_bundle_mixture(path, ds, max_iter=3, pairing="nearest")
