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


def _free_ports(n):
    import socket

    ports = []
    for _ in range(n):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            ports.append(s.getsockname()[1])
    return ports


def _assert_closed(ports):
    import socket

    for port in ports:
        with socket.socket() as s, pytest.raises(ConnectionRefusedError):
            s.connect(("127.0.0.1", port))


@pytest.mark.parametrize("transports", [[], ["--rest"], ["--rest", "--no-grpc"]],
                         ids=["grpc", "grpc+rest", "rest"])
def test_a_failed_warm_up_exits_2_with_one_line_and_leaves_nothing_listening(tmp_path, capsys, monkeypatch,
                                                                             transports):
    from service.predictor import Predictor

    def fail(*_args, **_kwargs):
        raise RuntimeError("expected scalar type Double but found Float")

    monkeypatch.setattr(Predictor, "_run_trajectory_group", fail)
    bundle = make_random_bundle(tmp_path / "traj", variant="tiny", seed=0)
    ports = _free_ports(3)
    code = main(["serve", "--trajectory-bundle", str(bundle), "--grpc-port", str(ports[0]), "--metrics-port",
                 str(ports[1]), "--rest-port", str(ports[2]), "--compute", "thread", *transports])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith("error: warm-up of bucket") and "Double but found Float" in err[0]
    _assert_closed(ports)  # the gRPC listener, the metrics server and the REST port are closed


@pytest.mark.parametrize("taken", ["grpc", "metrics", "rest"])
def test_a_taken_port_exits_2_with_one_line_naming_it_and_closes_the_others(tmp_path, capsys, taken):
    import socket

    bundle = make_random_bundle(tmp_path / "traj", variant="tiny", seed=0)
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        ports = dict(zip(["grpc", "metrics", "rest"], _free_ports(3), strict=True)) | {taken: busy.getsockname()[1]}
        code = main(["serve", "--trajectory-bundle", str(bundle), "--grpc-port", str(ports["grpc"]), "--metrics-port",
                     str(ports["metrics"]), "--rest-port", str(ports["rest"]), "--compute", "process", "--rest"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    what = {"grpc": "gRPC", "metrics": "metrics", "rest": "REST"}[taken]
    assert err[0].startswith(f"error: could not serve {what} on 127.0.0.1:{ports[taken]}: "), err
    _assert_closed([port for name, port in ports.items() if name != taken])
