"""model/bundle.py: one loader dispatching on the manifest's domain."""

from __future__ import annotations

import json

import pytest

from model.bundle import bundle_domain, load_predictor
from model.checkpoint import BundleError
from model.image.bundle import ImagePredictor, make_random_image_bundle
from model.trajectory.bundle import make_random_bundle
from model.trajectory.predictor import TrajectoryPredictor


@pytest.fixture(scope="module")
def bundles(tmp_path_factory):
    root = tmp_path_factory.mktemp("bundles")
    return make_random_bundle(root / "traj", variant="tiny", seed=0), make_random_image_bundle(root / "img", seed=0)


def test_dispatches_on_the_manifest_domain(bundles):
    traj, img = bundles
    assert bundle_domain(traj) == "trajectory" and bundle_domain(img) == "image"
    t = load_predictor(traj)
    i = load_predictor(img)
    assert isinstance(t, TrajectoryPredictor) and isinstance(i, ImagePredictor)
    assert t.info["bundle_hash"] == json.loads((traj / "manifest.json").read_text())["bundle_hash"]
    assert isinstance(load_predictor(traj, domain="trajectory"), TrajectoryPredictor)


def test_a_bundle_of_the_other_domain_is_refused_naming_the_manifest(bundles):
    traj, img = bundles
    with pytest.raises(BundleError, match=r"manifest.json: bundle domain is 'image', expected 'trajectory'"):
        load_predictor(img, domain="trajectory")
    with pytest.raises(BundleError, match=r"manifest.json: bundle domain is 'trajectory', expected 'image'"):
        load_predictor(traj, domain="image")


def test_unknown_domain_and_missing_manifest(tmp_path, bundles):
    with pytest.raises(BundleError, match="manifest.json missing"):
        load_predictor(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"domain": "audio"}))
    with pytest.raises(BundleError, match=r"unknown bundle domain 'audio'"):
        load_predictor(tmp_path)
