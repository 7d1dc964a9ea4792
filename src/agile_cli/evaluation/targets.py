"""Every target, in its sets (`experiments.result.TARGET_SETS`: paper, skills, transfer), gathered
from where each is declared: an experiment's `targets` (evaluation/experiments/) and the transfer
conditions' (evaluation/transfer.py). `agile bench targets` and `agile bench pipeline` read them here.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from agile_cli.evaluation.experiments import EXPERIMENTS
from agile_cli.evaluation.experiments.result import LEGACY_SET_NAMES, TARGET_SETS, Target
from agile_cli.evaluation.report import METRICS_FILE
from agile_cli.evaluation.transfer import TRANSFER_TARGETS

_DECLARED = tuple(t for experiment in EXPERIMENTS.values() for t in experiment.targets) + TRANSFER_TARGETS
TARGETS: tuple[Target, ...] = tuple(t for name in TARGET_SETS for t in _DECLARED if t.set == name)
"""Every target, set by set (paper, skills, transfer), each set in the suite's order."""


def targets_of(set_name: str) -> tuple[Target, ...]:
    return tuple(t for t in TARGETS if t.set == set_name)


def read_targets(evaluate_dir: Path, targets: tuple[Target, ...] = TARGETS) -> list[dict[str, Any]]:
    """Each target with the value its evaluation measured and whether it is met: the nominal
    suite's `evaluate_dir/metrics.json`, a variant's `evaluate_dir/<variant>/metrics.json`. A
    missing evaluation or key reads None (not met)."""
    evaluate_dir = Path(evaluate_dir)
    cache: dict[str | None, dict[str, Any]] = {}

    def experiments(variant: str | None) -> dict[str, Any]:
        if variant not in cache:
            path = evaluate_dir / (variant or "") / METRICS_FILE
            try:
                cache[variant] = json.loads(path.read_text())["experiments"]
            except (OSError, ValueError, KeyError):
                cache[variant] = {}
        return cache[variant]

    rows = []
    for t in targets:
        value = experiments(t.variant).get(t.experiment, {}).get("summary", {}).get(t.key)
        rows.append({"target": t.name, "set": t.set, "bound": t.bound, "value": value, "met": t.met(value)})
    return rows


def row_set(row: dict[str, Any]) -> str:
    """A result row's set, also of rows written before the sets had names ("version": "v1" / "v2")."""
    return row.get("set") or LEGACY_SET_NAMES.get(row.get("version", ""), row.get("version", "?"))
