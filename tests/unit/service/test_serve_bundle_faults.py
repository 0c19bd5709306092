"""`cuae serve` on a damaged bundle: exit code 2 and one `error: ...` line naming the file (no traceback)."""

import json

import pytest
import torch
from safetensors.torch import load_file, save_file

from cuae_cli.main import main
from model.checkpoint import file_sha256
from model.trajectory.bundle import make_random_bundle


def _rehash(bundle):
    manifest = json.loads((bundle / "manifest.json").read_text())
    manifest["files"] = {name: file_sha256(bundle / name) for name in manifest["files"]}
    (bundle / "manifest.json").write_text(json.dumps(manifest))


def _corrupt_header(bundle):
    weights = bundle / "weights.safetensors"
    data = bytearray(weights.read_bytes())
    data[:8] = (2**62).to_bytes(8, "little")
    weights.write_bytes(bytes(data))


def _nan_weights(bundle):
    weights = bundle / "weights.safetensors"
    state = load_file(str(weights))
    name = sorted(k for k, v in state.items() if v.is_floating_point())[0]
    state[name] = torch.full_like(state[name], float("nan"))
    save_file(state, str(weights))


@pytest.mark.parametrize("damage, message", [(_corrupt_header, "not a readable safetensors file"),
                                             (_nan_weights, "non-finite values")])
def test_damaged_bundle_exits_2_with_one_line(tmp_path, capsys, damage, message):
    bundle = make_random_bundle(tmp_path / "traj", variant="tiny", seed=0)
    damage(bundle)
    _rehash(bundle)  # the manifest matches: only the content is bad
    code = main(["serve", "--trajectory-bundle", str(bundle), "--grpc-port", "0", "--metrics-port", "0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1, err
    assert err[0].startswith("error: ") and "weights.safetensors" in err[0] and message in err[0]
