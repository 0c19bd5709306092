"""Helpers every `cuae` subcommand shares: usage errors (exit code 2, defined in model.errors) and the final JSON
line."""

from __future__ import annotations

import json
import math
import sys
from typing import Any

from model.errors import UsageError

__all__ = ["UsageError", "emit_json", "json_safe"]


def json_safe(obj: Any) -> Any:
    """`obj` with non-finite floats as None, numpy/torch scalars as Python numbers and dict keys as strings."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):  # numpy / torch scalars
        try:
            return json_safe(obj.item())
        except (TypeError, ValueError):
            return str(obj)
    return obj


def emit_json(obj: dict[str, Any]) -> None:
    """Print `obj` as the final single JSON line on stdout (non-finite floats become null)."""
    sys.stdout.write(json.dumps(json_safe(obj), sort_keys=True) + "\n")
    sys.stdout.flush()
