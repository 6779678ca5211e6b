"""Values to plain JSON: what `json.dumps` and msgpack clients take without surprises."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def jsonable(obj: Any) -> Any:
    """`obj` with string keys, lists for tuples and arrays, Python numbers for numpy scalars,
    and None for NaN and inf (JSON has no non-finite numbers), recursively."""
    if isinstance(obj, bool | None | str):
        return obj
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, int):
        return obj
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    return obj
