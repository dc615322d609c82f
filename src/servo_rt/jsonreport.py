"""JSON reports (demo, paper figures, benchmarks): numpy scalars become Python numbers, a
figure that was not measured (NaN, inf) becomes null, paths become strings."""
from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np


def clean(v: Any) -> Any:
    """JSON-ready: numpy scalars to Python, non-finite floats to None, paths to str."""
    if isinstance(v, Mapping):
        return {str(k): clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [clean(x) for x in v]
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, Path):
        return str(v)
    return v


def write_json(path: str | Path, data: Mapping[str, Any], *, indent: int = 2) -> Path:
    """``clean(data)`` as JSON (strict: no NaN) to ``path``, its folder made if missing."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(clean(data), indent=indent, allow_nan=False) + "\n")
    return p


__all__ = ["clean", "write_json"]
