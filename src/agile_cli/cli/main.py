"""`agile`: train, continue, evaluate and inspect quadruped locomotion runs.

Every command that takes RUN accepts a run directory (e.g. runs/small-s3-20261212-101500)
or a run name under runs/. The app and its error handling are in `cli/app.py`; this module
adds the commands of the command files beside it, in the order `agile --help` lists them.
"""

from __future__ import annotations

from agile_cli.cli import bench_cmds, evaluate_cmds, train_cmds
from agile_cli.cli.app import app
from agile_cli.interrupts import interrupts_held


def _register_commands() -> None:
    train_cmds.register(app)
    evaluate_cmds.register(app)
    bench_cmds.register(app)
    # commands defined beside their subsystems (symmetry, export, ...)
    with interrupts_held():
        from agile_cli.cli import export_cmds, runs_cmds, symmetry_cmds, symmetry_stage_cmds

    runs_cmds.register(app)
    symmetry_cmds.register(app)
    symmetry_stage_cmds.register(app)
    export_cmds.register(app)


_register_commands()  # the console script and `python -m agile_cli.cli.entry` run `app` (cli/entry.py)
