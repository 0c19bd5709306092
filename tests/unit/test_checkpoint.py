import json

import pytest
import torch

from model.checkpoint import BundleError, check_state_dict, load_bundle_files, save_bundle_files


def _save(tmp_path, **kw):
    net = torch.nn.Linear(3, 2)
    out = save_bundle_files(tmp_path / "b", domain="trajectory", name="t", config={"a": 1},
                            state_dict=net.state_dict(), **kw)
    return net, out


def test_round_trip_keeps_weights_config_and_hash(tmp_path):
    net, out = _save(tmp_path)
    files = load_bundle_files(out, domain="trajectory")
    assert files.config == {"a": 1}
    assert torch.equal(files.state_dict["weight"], net.weight.detach())
    assert len(files.bundle_hash) == 16
    other = torch.nn.Linear(3, 2)
    check_state_dict(other, files.state_dict, "x")
    assert torch.equal(other.weight, net.weight)


def test_refuses_wrong_domain_version_and_tampering(tmp_path):
    _, out = _save(tmp_path)
    with pytest.raises(BundleError, match="domain"):
        load_bundle_files(out, domain="image")
    (out / "config.json").write_text('{"a": 2}')
    with pytest.raises(BundleError, match="sha256"):
        load_bundle_files(out, domain="trajectory")
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["format_version"] = 999
    (out / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(BundleError, match="format version"):
        load_bundle_files(out, domain="trajectory")


def test_refuses_weights_that_do_not_fit(tmp_path):
    _, out = _save(tmp_path)
    files = load_bundle_files(out, domain="trajectory")
    with pytest.raises(BundleError, match="shape mismatch"):
        check_state_dict(torch.nn.Linear(4, 2), files.state_dict, "b")


def _rehash(out):
    """Make the manifest match the files again (a corruption the sha256 check cannot see)."""
    from model.checkpoint import file_sha256

    manifest = json.loads((out / "manifest.json").read_text())
    manifest["files"] = {name: file_sha256(out / name) for name in manifest["files"]}
    (out / "manifest.json").write_text(json.dumps(manifest))


def test_corrupted_safetensors_header_is_one_bundle_error(tmp_path):
    _, out = _save(tmp_path)
    weights = out / "weights.safetensors"
    data = bytearray(weights.read_bytes())
    data[:8] = (2**62).to_bytes(8, "little")  # header length far beyond the file: "header too large"
    weights.write_bytes(bytes(data))
    _rehash(out)
    with pytest.raises(BundleError, match=r"weights\.safetensors: not a readable safetensors file"):
        load_bundle_files(out, domain="trajectory")


def test_non_finite_weights_are_refused_naming_the_tensor(tmp_path):
    net = torch.nn.Linear(3, 2)
    state = net.state_dict()
    state["bias"] = torch.tensor([0.0, float("nan")])
    out = save_bundle_files(tmp_path / "b", domain="trajectory", name="t", config={"a": 1}, state_dict=state)
    with pytest.raises(BundleError, match=r"tensor 'bias' has 1 non-finite values"):
        load_bundle_files(out, domain="trajectory")
