"""Many runs side by side: find them, summarize each, and tell which config keys differ.

What `agile runs list` and `agile runs compare` print, and how `agile symmetry-report`
finds its runs. A run is a folder with a `manifest.json`, read by `run.summary.load_run`;
runs in progress and killed runs are read as far as they got.
"""

from __future__ import annotations

import fnmatch
import glob as globbing  # `glob` is filter_runs' option
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from agile_cli.run.layout import RunError
from agile_cli.run.summary import RunSummary


def discover_runs(root: Path) -> list[Path]:
    """Every run folder under `root` (any depth: sweeps nest their runs), sorted."""
    return sorted(p.parent for p in Path(root).glob("**/manifest.json"))


def _has_glob_magic(text: str) -> bool:
    return any(ch in text for ch in "*?[")


def expand_run_paths(arguments: Iterable[str]) -> list[Path]:
    """Run directories from command-line arguments.

    Patterns the shell left unexpanded (it does so when nothing matches, or when they
    are quoted) are expanded here; one that matches nothing is an error. The sweep
    writes each run's output to `<run_dir>.log` next to it, so a file `X.log` beside a
    run directory `X` is skipped: `runs/fig6/*` then means the runs of that sweep.
    """
    arguments = list(arguments)
    if not arguments:
        raise RunError("no runs given: pass run directories, e.g. runs/fig6/*")
    paths: list[Path] = []
    for argument in arguments:
        if not Path(argument).exists() and _has_glob_magic(argument):
            matches = sorted(globbing.glob(argument))
            if not matches:
                raise RunError(f"{argument}: no run directory matches this pattern")
            paths.extend(Path(m) for m in matches)
        else:
            paths.append(Path(argument))
    selected = [p for p in paths if not (p.suffix == ".log" and p.is_file() and p.with_suffix("").is_dir())]
    if not selected:
        raise RunError(f"no run directories among {' '.join(arguments)}")
    return list(dict.fromkeys(selected))  # a run named twice counts once


def filter_runs(runs: list[RunSummary], *, status: str | None = None, preset: str | None = None,
                glob: str | None = None) -> list[RunSummary]:
    """Runs whose status and preset equal the given ones and whose name or path matches `glob`."""
    out = []
    for run in runs:
        if status is not None and run.status != status:
            continue
        if preset is not None and run.preset != preset:
            continue
        if glob is not None and not (fnmatch.fnmatch(run.name, glob) or fnmatch.fnmatch(str(run.path), glob)):
            continue
        out.append(run)
    return out


def flatten(config: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """{'ppo': {'clip': 0.2}} -> {'ppo.clip': 0.2} (lists and tuples stay values)."""
    out: dict[str, Any] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


_MISSING = object()


def config_differences(configs: list[dict[str, Any]], missing: Any = None,
                       ignore: Callable[[str], bool] = lambda key: False) -> dict[str, list[Any]]:
    """The dotted config keys (not `ignore`d) whose values are not the same in every
    config, with each config's value (`missing` where a config lacks the key), in key order."""
    flat = [flatten(c) for c in configs]
    keys = sorted(k for k in set().union(*flat) if not ignore(k)) if flat else []
    diff = {}
    for key in keys:
        values = [f.get(key, _MISSING) for f in flat]
        if any(v != values[0] for v in values[1:]):
            diff[key] = [missing if v is _MISSING else v for v in values]
    return diff


def compare_runs(runs: list[RunSummary]) -> dict[str, Any]:
    """What `agile runs compare` shows: differing config keys, final metrics, stage statuses."""
    readable = [r for r in runs if r.manifest is not None]
    return {
        "runs": [r.as_dict() for r in runs],
        "config_differences": config_differences([r.manifest.config for r in readable]) if len(readable) > 1 else {},
        "config_runs": [r.name for r in readable],
    }
