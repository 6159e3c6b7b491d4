"""JSON files that a killed run never leaves torn: written to a temporary name, then renamed;
NaN and infinity written as null (JSON has neither)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np


def write_json(path: Path, doc: dict[str, Any]) -> None:
    """Write atomically (tmp + rename) so a killed run never leaves a torn summary."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(_finite(doc), indent=1, allow_nan=False, default=_json_default))
    tmp.replace(path)


def _finite(x: Any) -> Any:
    """NaN/inf -> None (JSON has no NaN), recursively."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    if isinstance(x, float | np.floating) and not math.isfinite(float(x)):
        return None
    return x


def _json_default(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")
