"""The one rule for writing metrics as JSON (logs, metrics files, every `--json` output)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from agile_cli.cli.console import json_text
from agile_cli.jsonable import plain_json


def test_nan_and_infinities_become_null_at_any_depth():
    value = {"a": float("nan"), "b": [1.0, float("inf"), (float("-inf"), 2)], "c": {"d": np.float32("nan")}}
    assert plain_json(value) == {"a": None, "b": [1.0, None, [None, 2]], "c": {"d": None}}


def test_numpy_values_become_python_values():
    out = plain_json({"x": np.float64(1.5), "n": np.int64(3), "ok": np.bool_(True), "v": np.arange(3), np.int32(7): "k"})
    assert out == {"x": 1.5, "n": 3, "ok": True, "v": [0, 1, 2], "7": "k"}
    assert [type(out[k]) for k in ("x", "n", "ok")] == [float, int, bool]
    assert type(out["v"][0]) is int


def test_strict_names_the_field_of_an_unknown_type_and_lenient_passes_it_on():
    with pytest.raises(TypeError, match=r"message\.terms\[1\]: cannot write a value of type object"):
        plain_json({"terms": [1, object()]}, "message", strict=True)
    with pytest.raises(TypeError, match="object keys must be strings, got tuple"):
        plain_json({(1, 2): 3}, "message", strict=True)
    marker = object()
    assert plain_json({"x": marker})["x"] is marker  # left for json.dumps(default=...)


def test_json_text_is_standard_json():
    text = json_text({"kl": float("nan"), "lr": np.float64(3e-4)})
    assert "NaN" not in text and json.loads(text) == {"kl": None, "lr": 3e-4}


def test_the_module_does_not_import_numpy():
    # `agile runs list --json` must start fast: the shared rule may not pull numpy in
    code = "import sys, agile_cli.jsonable; print('numpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
