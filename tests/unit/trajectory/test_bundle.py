import json

import pytest
import torch

from model.checkpoint import BundleError
from model.trajectory.bundle import load_bundle, load_model, make_random_bundle, rebundle, save_bundle
from model.trajectory.config import get_variant


def test_random_bundle_round_trip_is_deterministic(tmp_path, batch):
    a = load_bundle(make_random_bundle(tmp_path / "a", seed=3))
    b = load_bundle(make_random_bundle(tmp_path / "b", seed=3))
    c = load_bundle(make_random_bundle(tmp_path / "c", seed=4))
    assert a.info["bundle_hash"] == b.info["bundle_hash"] != c.info["bundle_hash"]
    assert torch.equal(a.predict(batch).xy, b.predict(batch).xy)
    assert a.sample_config == get_variant("tiny").sample


def test_saved_model_predicts_the_same_after_loading(tmp_path, batch):
    pred = load_bundle(make_random_bundle(tmp_path / "x", variant="tiny_gmm", seed=1))
    again = save_bundle(tmp_path / "y", pred.model, data_manifest={"k": 1}, metrics={"m": 2.0})
    loaded = load_bundle(again)
    assert torch.equal(pred.predict(batch).xy, loaded.predict(batch).xy)
    manifest = json.loads((again / "manifest.json").read_text())
    assert manifest["extra"]["data_manifest"] == {"k": 1} and manifest["extra"]["variant"] == "tiny_gmm"


def test_tampered_weights_are_refused(tmp_path):
    path = make_random_bundle(tmp_path / "b")
    with open(path / "weights.safetensors", "r+b") as fh:
        fh.seek(-4, 2)
        fh.write(b"\x00\x01\x02\x03")
    with pytest.raises(BundleError, match="sha256"):
        load_bundle(path)


def _rewrite(path, name, text):
    """Change one file and fix its hash in the manifest (a consistent but wrong bundle)."""
    from model.checkpoint import file_sha256

    (path / name).write_text(text)
    m = json.loads((path / "manifest.json").read_text())
    m["files"][name] = file_sha256(path / name)
    (path / "manifest.json").write_text(json.dumps(m))


def test_config_weight_mismatch_is_refused(tmp_path):
    path = make_random_bundle(tmp_path / "b")
    cfg = json.loads((path / "config.json").read_text())
    cfg["latent"]["dim"] = 9
    _rewrite(path, "config.json", json.dumps(cfg))
    with pytest.raises(BundleError, match="weights do not match"):
        load_bundle(path)


def test_unknown_config_key_is_refused(tmp_path):
    path = make_random_bundle(tmp_path / "b")
    cfg = json.loads((path / "config.json").read_text())
    cfg["decoder"]["wings"] = 2
    _rewrite(path, "config.json", json.dumps(cfg))
    with pytest.raises(BundleError, match="wings"):
        load_bundle(path)


def test_normalisation_mismatch_is_refused(tmp_path):
    path = make_random_bundle(tmp_path / "b")
    _rewrite(path, "normalisation.json", json.dumps({"feature_scaling": "zscore"}))
    with pytest.raises(BundleError, match="normalisation"):
        load_bundle(path)


def test_wrong_domain_and_missing_manifest_are_refused(tmp_path):
    path = make_random_bundle(tmp_path / "b")
    m = json.loads((path / "manifest.json").read_text())
    m["domain"] = "image"
    (path / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError, match="domain"):
        load_bundle(path)
    with pytest.raises(BundleError, match="manifest"):
        load_bundle(tmp_path / "nothing")


def test_cxp_bundle_without_mixture_is_refused(tmp_path):
    from model.trajectory.bundle import init_model

    model = init_model(get_variant("tiny_cxp"), 0)
    path = save_bundle(tmp_path / "cxp", model)
    with pytest.raises(BundleError, match="fit-mixture"):
        load_bundle(path)
    with pytest.raises(ValueError, match="fitted mixture"):
        make_random_bundle(tmp_path / "r", variant="tiny_cxp")


def test_rebundle_keeps_the_weights_under_another_inference_and_refuses_another_model(tmp_path):
    src = make_random_bundle(tmp_path / "src", "tiny", seed=3)
    cxp = get_variant("tiny_cxp")
    out = rebundle(src, tmp_path / "cxp", cxp)
    a, b = load_model(src)[0], load_model(out, require_mixture=False)[0]
    assert b.cfg.name == "tiny_cxp" and b.cfg.inference.method == "cxp"
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values(), strict=True))
    with pytest.raises(BundleError, match="another config"):
        rebundle(src, tmp_path / "other", get_variant("tiny_cvae"))
