"""TLS and mutual TLS on the real gRPC server (certificates made with the openssl CLI), and the message size cap."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import grpc
import pytest

from clients.grpc_client import ClientConfig, CuaeClient
from tests.integration.service_helpers import make_bundles, make_scene, start_server

pytestmark = pytest.mark.integration
OPENSSL = shutil.which("openssl")


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run([OPENSSL, *args], cwd=cwd, check=True, capture_output=True)


def make_pki(d: Path) -> None:
    """A CA, a server certificate for localhost/127.0.0.1 and a client certificate, EC P-256."""
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    _openssl("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", "2", "-subj", "/CN=cuae-test-ca",
             cwd=d)
    (d / "san.ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    for name in ("server", "client"):
        _openssl("req", *ec, "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN={name}", cwd=d)
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
                 "-out", f"{name}.pem", "-days", "2", "-extfile", "san.ext", cwd=d)


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> Path:
    if OPENSSL is None:
        pytest.skip("openssl CLI not installed")
    d = tmp_path_factory.mktemp("pki")
    make_pki(d)
    return d


@pytest.fixture(scope="module")
def bundle(tmp_path_factory) -> Path:
    return make_bundles(tmp_path_factory.mktemp("tlsb"))[0]


def test_tls_and_mutual_tls(pki, bundle):
    srv = start_server(bundle, None, tls_cert=pki / "server.pem", tls_key=pki / "server.key",
                       tls_client_ca=pki / "ca.pem")
    try:
        mtls = ClientConfig(srv.target, timeout_s=20, retries=0, tls_ca=pki / "ca.pem", tls_cert=pki / "client.pem",
                            tls_key=pki / "client.key")
        with CuaeClient(mtls) as c:
            assert c.health() == "SERVING" and len(c.predict(make_scene(1)).agents) == 4
        no_client_cert = ClientConfig(srv.target, timeout_s=5, retries=0, tls_ca=pki / "ca.pem")
        with CuaeClient(no_client_cert) as c, pytest.raises(grpc.RpcError) as err:
            c.health()
        assert err.value.code() == grpc.StatusCode.UNAVAILABLE
        with CuaeClient(ClientConfig(srv.target, timeout_s=5, retries=0)) as c, pytest.raises(grpc.RpcError):
            c.health()  # plaintext against a TLS port
    finally:
        srv.close()


def test_server_only_tls(pki, bundle):
    srv = start_server(bundle, None, tls_cert=pki / "server.pem", tls_key=pki / "server.key")
    try:
        with CuaeClient(ClientConfig(srv.target, timeout_s=20, tls_ca=pki / "ca.pem")) as c:
            assert c.model_info().loaded
    finally:
        srv.close()


def test_message_size_cap(bundle):
    srv = start_server(bundle, None, max_message_bytes=64 * 1024)
    try:
        with CuaeClient(ClientConfig(srv.target, timeout_s=20, retries=0)) as c:
            big = make_scene(2, n_lines=200)  # about 200 x 25 points
            with pytest.raises(grpc.RpcError) as err:
                c.predict(big)
            assert err.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
            assert len(c.predict(make_scene(2)).agents) == 4
    finally:
        srv.close()
