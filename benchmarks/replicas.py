"""Replicas of `python -m cuae_cli serve` behind nginx on loopback, for benchmarks.scale_out and its integration test.

`Replica` is one server subprocess on a fixed port (so a restart comes back where nginx expects it);
`Balancer` renders deploy/nginx/nginx.conf.template for a list of replica ports and runs Debian's nginx on it.
Both stop by themselves (context managers) and bound every wait.
"""

from __future__ import annotations

import json
import os
import re
import select
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
NGINX_TEMPLATE = REPO / "deploy" / "nginx" / "nginx.conf.template"
_VAR = re.compile(r"\$\{(CUAE_LB_\w+)\}")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def nginx_binary() -> str | None:
    """Debian's nginx (in /usr/sbin, which a non-root PATH may lack), or None."""
    return shutil.which("nginx") or next((p for p in ("/usr/sbin/nginx",) if os.access(p, os.X_OK)), None)


def render_nginx_conf(listen: str, upstream_ports: list[int], runtime_dir: Path, fail_timeout_s: int = 10) -> str:
    """The committed template with its CUAE_LB_* variables filled in (every one must be given)."""
    servers = " ".join(f"server 127.0.0.1:{p} max_fails=1 fail_timeout={fail_timeout_s}s;" for p in upstream_ports)
    values = {"CUAE_LB_LISTEN": listen, "CUAE_LB_RUNTIME_DIR": str(runtime_dir), "CUAE_LB_UPSTREAMS": servers}

    def sub(m: re.Match) -> str:
        if m.group(1) not in values:
            raise KeyError(f"{NGINX_TEMPLATE}: unknown variable {m.group(1)}")
        return values[m.group(1)]

    return _VAR.sub(sub, NGINX_TEMPLATE.read_text())


def _wait_port(port: int, timeout_s: float, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"process exited with {proc.returncode} before port {port} opened")
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(f"port {port} not open after {timeout_s} s")


class Balancer:
    """nginx on 127.0.0.1:`port` in front of `upstream_ports` (its own prefix, pid and logs under `runtime_dir`)."""

    def __init__(self, upstream_ports: list[int], runtime_dir: Path, port: int | None = None):
        binary = nginx_binary()
        if binary is None:
            raise FileNotFoundError("nginx is not installed (Debian package `nginx`)")
        self.port = port or free_port()
        self.runtime_dir = Path(runtime_dir)
        self.runtime_dir.mkdir(parents=True, exist_ok=True)
        self.conf = self.runtime_dir / "nginx.conf"
        self.conf.write_text(render_nginx_conf(f"127.0.0.1:{self.port}", upstream_ports, self.runtime_dir))
        check = subprocess.run([binary, "-t", "-q", "-c", str(self.conf), "-p", str(self.runtime_dir)],
                               capture_output=True, text=True, timeout=30)
        if check.returncode != 0:
            raise RuntimeError(f"nginx -t rejected {self.conf}: {check.stderr.strip()}")
        self.proc = subprocess.Popen([binary, "-c", str(self.conf), "-p", str(self.runtime_dir)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        _wait_port(self.port, 15, self.proc)
        self.target = f"127.0.0.1:{self.port}"

    def worker_pid(self) -> int:
        """The nginx worker (the master only supervises; worker_processes 1)."""
        children = Path(f"/proc/{self.proc.pid}/task/{self.proc.pid}/children")
        pids = children.read_text().split() if children.exists() else []
        return int(pids[0]) if pids else self.proc.pid

    def error_log(self) -> str:
        path = self.runtime_dir / "error.log"
        return path.read_text() if path.exists() else ""

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGQUIT)  # graceful: finish in-flight requests
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)

    def __enter__(self) -> Balancer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Replica:
    """`python -m cuae_cli serve` with one torch thread on a fixed gRPC port; start / SIGTERM / kill -9 / restart."""

    def __init__(self, bundle: Path, port: int | None = None, threads: int = 1, grace_s: float = 5.0,
                 extra: list[str] | None = None, env: dict[str, str] | None = None):
        self.bundle, self.port, self.threads, self.grace_s = bundle, port or free_port(), threads, grace_s
        self.extra = list(extra or [])
        self.env = dict(env or {})  # CUAE_* settings
        self.proc: subprocess.Popen | None = None
        self.metrics_port: int | None = None

    @property
    def target(self) -> str:
        return f"127.0.0.1:{self.port}"

    def start(self, timeout_s: float = 300.0) -> None:
        """Start and wait for the ready line (the server prints it once warmed up and SERVING)."""
        cmd = [sys.executable, "-m", "cuae_cli", "serve", "--trajectory-bundle", str(self.bundle),
               "--grpc-port", str(self.port), "--metrics-port", "0", "--torch-threads", str(self.threads),
               "--grace-s", str(self.grace_s), "--log-level", "WARNING", *self.extra]
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "proto")]),
               "OMP_NUM_THREADS": str(self.threads), **self.env}
        self.proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                                     env=env)
        # bounded wait for the ready line (or EOF when the server exits on bad input)
        ready_fds, _, _ = select.select([self.proc.stdout], [], [], timeout_s)
        line = self.proc.stdout.readline() if ready_fds else ""
        try:
            ready = json.loads(line)
            assert ready.get("event") == "ready" and int(ready["grpc_port"]) == self.port
        except (json.JSONDecodeError, KeyError, AssertionError) as exc:
            self.kill()
            raise RuntimeError(f"replica on port {self.port} did not start: {line!r}") from exc
        self.metrics_port = int(ready["metrics_port"])

    def terminate(self, timeout_s: float = 30.0) -> float:
        """SIGTERM (drain) and wait for the exit; returns the seconds it took."""
        assert self.proc is not None
        t = time.monotonic()
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
        return time.monotonic() - t

    def kill(self) -> None:
        """kill -9: no drain, connections reset."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def close(self) -> None:
        if self.alive():
            self.terminate(timeout_s=self.grace_s + 5)
        if self.proc is not None and self.proc.stdout is not None:
            self.proc.stdout.close()
