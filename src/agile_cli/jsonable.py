"""Plain JSON data from what the project's metrics hold: the one rule for NaN, numpy and keys.

Used by the MCAP logs (strict: an unknown type is a bug, named by its field), the evaluation's
metrics files and every `--json` output. JSON has no NaN or infinity, and `NaN` in a file is
rejected by jq and most parsers, so a diverged metric is written as null.

numpy is not imported here: `agile runs list --json` must start fast, and where numpy was never
imported no value can be a numpy value.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from typing import Any


def plain_json(value: Any, where: str = "value", *, strict: bool = False) -> Any:
    """`value` as JSON data: numpy arrays and scalars become lists and Python numbers, tuples
    lists, dict keys strings, NaN and infinite floats None, recursively. Anything else is
    returned as it is (for `json.dumps(default=...)`), or with `strict` raises TypeError naming
    the field (`where`, extended with keys and indices on the way down)."""
    np = sys.modules.get("numpy")
    if np is not None:
        if isinstance(value, np.ndarray):
            value = value.tolist()
        elif isinstance(value, np.generic):
            value = value.item()
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {_key(k, where, strict): plain_json(v, f"{where}.{k}", strict=strict) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain_json(v, f"{where}[{i}]", strict=strict) for i, v in enumerate(value)]
    if strict:
        raise TypeError(f"{where}: cannot write a value of type {type(value).__name__} as JSON")
    return value


def _key(key: Any, where: str, strict: bool) -> str:
    np = sys.modules.get("numpy")
    if np is not None and isinstance(key, np.integer):
        key = key.item()
    if isinstance(key, str) or (isinstance(key, int) and not isinstance(key, bool)):
        return str(key)
    if strict:
        raise TypeError(f"{where}: object keys must be strings, got {type(key).__name__}")
    return str(key)
