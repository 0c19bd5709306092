"""deploy/nginx: the template's failover and timeouts fit the clients' deadlines (no nginx needed)."""

from __future__ import annotations

import re

import pytest

from benchmarks.replicas import NGINX_TEMPLATE, render_nginx_conf
from clients.grpc_client import ClientConfig
from service.settings import Settings


def directive(text: str, name: str) -> str:
    m = re.search(rf"^\s*{name}\s+([^;]+);", text, re.M)
    assert m, name
    return m.group(1).strip()


def test_template_proxies_grpc_over_http2_with_failover():
    text = NGINX_TEMPLATE.read_text()
    assert directive(text, "listen").endswith("http2")
    assert directive(text, "grpc_pass") == "grpc://cuae_grpc"
    retry_on = directive(text, "grpc_next_upstream").split()
    assert {"error", "timeout", "non_idempotent"} <= set(retry_on)  # gRPC calls are POSTs
    assert int(directive(text, "grpc_next_upstream_tries")) >= 2
    assert "$upstream_addr" in directive(text, "add_header")


@pytest.mark.parametrize("name", ["grpc_read_timeout", "grpc_send_timeout", "grpc_next_upstream_timeout",
                                  "grpc_connect_timeout"])
def test_timeouts_sit_below_the_clients_deadline(name):
    seconds = float(directive(NGINX_TEMPLATE.read_text(), name).removesuffix("s"))
    assert seconds < ClientConfig().timeout_s


def test_body_limit_matches_the_server_message_limit():
    size = directive(NGINX_TEMPLATE.read_text(), "client_max_body_size")
    assert int(size.removesuffix("m")) * 1024 * 1024 == Settings().max_message_bytes


def test_render_fills_every_variable(tmp_path):
    text = render_nginx_conf("127.0.0.1:8443", [1, 2], tmp_path)
    assert "${" not in text and "listen 127.0.0.1:8443 http2;" in text
    assert "server 127.0.0.1:1 max_fails=1" in text and "server 127.0.0.1:2 max_fails=1" in text
    assert f"pid {tmp_path}/nginx.pid;" in text
