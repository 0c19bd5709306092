#!/usr/bin/env bash
# PyTriton side of benchmarks.serve_load (issue 11): a venv from Debian's python3.11 (PyTriton fails under the
# pyenv 3.11.7 build: `_recursion_count`), with the project's pinned runtime (numpy 2, torch 2.13 CPU) for the bound
# function, and numpy 1.26 visible only to Triton's Python-backend stub (`triton_python_backend_stub`), which was
# built against numpy 1: a .pth file puts stub-numpy/ first on sys.path when the running binary is that stub
# (/proc/self/exe: inside the embedded interpreter sys.executable names the venv's python3, not the stub).
#   bash benchmarks/triton_setup.sh [VENV_DIR]      (default .venv-triton; idempotent)
set -euo pipefail
REPO="$(cd "$(dirname "$0")/.." && pwd)"
VENV="${1:-$REPO/.venv-triton}"
PY=/usr/bin/python3.11
if ! "$PY" -c "import ensurepip" 2>/dev/null; then
  apt-get install -y -q python3.11-venv
fi
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
PIP="$VENV/bin/python -m pip install -q"
# the project's own pins (requirements/lock.txt) for what the bound function imports, then PyTriton
LOCK="$REPO/requirements/lock.txt"
pins() { for p in "$@"; do grep -i "^$p==" "$LOCK"; done; }
$PIP $(pins numpy torch protobuf grpcio grpcio-health-checking safetensors pydantic pydantic-settings scipy pillow prometheus_client)
# PyTriton 0.7.0 declares numpy<2 for its whole package, but only the backend stub needs it: its other
# dependencies normally, then PyTriton itself without dependency resolution
# (tritonclient's grpc extra pins an older protobuf than the project's: its modules run with the project's pins)
$PIP pyzmq sh typing_inspect wrapt typer importlib_metadata python-rapidjson geventhttpclient aiohttp packaging \
  urllib3 $(pins numpy protobuf grpcio)
$PIP --no-deps tritonclient==2.61.0 nvidia-pytriton==0.7.0
SITE="$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
$PIP --no-deps --target "$VENV/stub-numpy" numpy==1.26.4
cat > "$SITE/zz_triton_stub_numpy.pth" <<PTH
import sys, os; os.path.basename(os.readlink("/proc/self/exe")).startswith("triton_python_backend_stub") and sys.path.insert(0, "$VENV/stub-numpy")
PTH
"$VENV/bin/python" -c "import pytriton, numpy, torch; print('pytriton ok, numpy', numpy.__version__, 'torch', torch.__version__)"
