"""Helpers every `cuae` subcommand shares: usage errors (exit code 2) and the final JSON line."""

from __future__ import annotations

import json
import math
import sys
from typing import Any


class UsageError(Exception):
    """Bad input from the user (a flag, a file, a line): printed as `error: ...`, exit code 2."""


def _clean(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    return obj


def emit_json(obj: dict[str, Any]) -> None:
    """Print `obj` as the final single JSON line on stdout (non-finite floats become null)."""
    sys.stdout.write(json.dumps(_clean(obj), sort_keys=True) + "\n")
    sys.stdout.flush()
