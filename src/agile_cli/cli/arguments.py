"""What every command shares: the RUN argument and the typed choices of the options.

Choice options are enums built from `agile_cli.choices`, so `--help` lists the values,
shell completion offers them and a wrong value is one `error:` line naming the option.
Nothing heavy is imported here: help and error messages stay fast.
"""

from __future__ import annotations

import enum
from pathlib import Path

from agile_cli import choices
from agile_cli.run.layout import require_run_dir

RUNS_ROOT = Path("runs")


def _choice(name: str, values: tuple[str, ...]) -> type[enum.Enum]:
    return enum.Enum(name, [(v, v) for v in values], type=str, module=__name__)


Preset = _choice("Preset", choices.PRESETS)
Controller = _choice("Controller", choices.CONTROLLERS)
ExportFormat = _choice("ExportFormat", choices.EXPORT_FORMATS)
Symmetry = _choice("Symmetry", choices.SYMMETRY_MODES)
RunStatus = _choice("RunStatus", choices.RUN_STATUSES)
Terrain = _choice("Terrain", choices.TERRAINS)
Motor = _choice("Motor", choices.MOTORS)


def value(choice: enum.Enum | None) -> str | None:
    """The plain string of a choice option (None stays None)."""
    return None if choice is None else choice.value


def resolve_run(run: str) -> Path:
    """RUN as given (a run directory) or a run name under runs/; one error line if it is neither."""
    path = Path(run)
    if not path.exists() and (RUNS_ROOT / run).exists():
        path = RUNS_ROOT / run
    return require_run_dir(path)  # RunError: one error line
