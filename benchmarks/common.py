"""Tiny shared helpers for `python -m benchmarks.NAME`: wall-clock timing and the results JSON.

Every benchmark writes benchmarks/results/NAME.json and prints the same JSON as its last stdout line.
"""

from __future__ import annotations

import json
import platform
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

from cuae_cli.common import json_safe

RESULTS_DIR = Path(__file__).resolve().parent / "results"

T = TypeVar("T")


def timed(fn: Callable[[], T]) -> tuple[T, float]:
    """Run `fn()` once and return (its value, wall seconds measured with perf_counter)."""
    start = time.perf_counter()
    value = fn()
    return value, time.perf_counter() - start


def environment() -> dict[str, Any]:
    """Versions and machine facts worth recording next to any timing."""
    info: dict[str, Any] = {"python": platform.python_version(), "machine": platform.machine()}
    try:
        import torch

        info["torch"] = torch.__version__
        info["torch_threads"] = torch.get_num_threads()
    except ImportError:  # pragma: no cover - torch is a core dependency
        pass
    return info


def write_result(name: str, result: dict[str, Any]) -> None:
    """Write `result` to benchmarks/results/NAME.json and print it as the final JSON line on stdout."""
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    payload = json_safe(dict(result))
    payload.setdefault("benchmark", name)
    text = json.dumps(payload, sort_keys=True)
    (RESULTS_DIR / f"{name}.json").write_text(json.dumps(payload, sort_keys=True, indent=2) + "\n")
    sys.stdout.write(text + "\n")
    sys.stdout.flush()


def publish(name: str, module: str, argv: list[str] | None, fields: dict[str, Any],
            markdown: Callable[[dict[str, Any]], str]) -> None:
    """Write benchmarks/results/NAME.md (`markdown` of the result) and NAME.json, printing the JSON: the result is
    the command line that ran `benchmarks.<module>`, then `fields`, then this machine's environment."""
    command = f"python -m benchmarks.{module} " + " ".join(sys.argv[1:] if argv is None else argv)
    result = {"command": command, **fields, "environment": environment()}
    write_atomic(RESULTS_DIR / f"{name}.md", markdown(result))
    write_result(name, result)


@contextmanager
def locked(path: Path) -> Iterator[None]:
    """An exclusive advisory lock (fcntl) on the file at `path`, for a read-modify-write of a results file that
    several processes of one benchmark share."""
    import fcntl

    with open(path, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        yield


def write_atomic(path: Path, text: str) -> None:
    """Write `text` to `path` through a temporary file renamed over it, so that a reader in another process never
    sees a half-written file."""
    import os

    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def claim(path: Path) -> bool:
    """Take a job of a benchmark that several processes share: a pid file at `path`.

    False when another live process holds it; a stale file (its process gone) is taken over.
    """
    import os

    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        try:
            pid = int(path.read_text())
            if pid != os.getpid():
                os.kill(pid, 0)
                return False
        except (ProcessLookupError, ValueError):
            pass
    path.write_text(str(os.getpid()))
    return True


def resume_results(path: Path, budget: dict, discard: bool) -> dict:
    """The results stored at `path` when they were made under `budget` (a benchmark resumes row by row); a fresh
    dict when there are none or `discard` is set; SystemExit when they hold rows of another budget."""
    results: dict = {"budget": budget, "rows": {}, "wall_s": 0.0}
    if path.exists():
        stored = json.loads(path.read_text())
        if stored.get("budget") == budget:
            return stored
        if not discard:
            raise SystemExit(f"{path} holds rows of another budget {stored.get('budget')}; pass --fresh to discard")
    return results

