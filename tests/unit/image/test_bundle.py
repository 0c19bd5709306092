"""Image bundles: the random test bundle, ImagePredictor contract, determinism and refusals."""

from __future__ import annotations

import json

import pytest
import torch

from model.checkpoint import BundleError
from model.image.bundle import load_image_bundle, make_random_image_bundle
from model.image.celeba import CELEBA_ATTRIBUTES


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    return make_random_image_bundle(tmp_path_factory.mktemp("b") / "random", seed=0)


def attrs(n=2, seed=0):
    return (torch.rand(n, 40, generator=torch.Generator().manual_seed(seed)) > 0.5).float()


def test_predictor_contract(bundle):
    p = load_image_bundle(bundle)
    assert p.attribute_names == list(CELEBA_ATTRIBUTES)
    assert set(p.info) >= {"name", "version", "bundle_hash", "latent_method", "methods"}
    assert p.info["methods"] == ["prior", "xp", "cxp"]
    for method in ("prior", "xp", "cxp", None):
        s = p.sample(attrs(), 3, method, seed=4)
        assert s.shape == (2, 3, 3, 64, 64) and float(s.min()) >= 0 and float(s.max()) <= 1
        assert torch.equal(s, p.sample(attrs(), 3, method, seed=4))
    assert not torch.equal(p.sample(attrs(), 2, "cxp", seed=1), p.sample(attrs(), 2, "cxp", seed=2))
    r = p.reconstruct(torch.rand(2, 3, 64, 64), attrs())
    assert r.shape == (2, 3, 64, 64)


def test_random_bundle_is_deterministic(bundle, tmp_path):
    again = make_random_image_bundle(tmp_path / "again", seed=0)
    assert load_image_bundle(again).info["bundle_hash"] == load_image_bundle(bundle).info["bundle_hash"]


def test_bad_requests(bundle):
    p = load_image_bundle(bundle)
    with pytest.raises(ValueError, match=r"shape \(B, 40\)"):
        p.sample(torch.zeros(2, 39), 1)
    with pytest.raises(ValueError, match=r"attrs\[1\]\[5\] \(Bangs\)"):
        bad = attrs()
        bad[1, 5] = 0.5
        p.sample(bad, 1)
    with pytest.raises(ValueError, match="method must be one of"):
        p.sample(attrs(), 1, "gmm")
    with pytest.raises(ValueError, match="num_samples"):
        p.sample(attrs(), 0)
    with pytest.raises(ValueError, match="images must have shape"):
        p.reconstruct(torch.rand(2, 3, 32, 32), attrs())


def test_refusals(bundle, tmp_path):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(bundle, bad)
    manifest = json.loads((bad / "manifest.json").read_text())
    manifest["domain"] = "trajectory"
    (bad / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(BundleError, match="domain"):
        load_image_bundle(bad)
    shutil.rmtree(bad)
    shutil.copytree(bundle, bad)
    (bad / "xp.json").write_text((bad / "xp.json").read_text() + " ")
    with pytest.raises(BundleError, match="xp.json: sha256"):
        load_image_bundle(bad)
