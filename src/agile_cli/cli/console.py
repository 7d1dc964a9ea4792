"""The CLI's consoles, shared by every command.

Printed lines are never wrapped (`soft_wrap`): status lines, paths and `--json` output are
read by scripts and tests, so they must not depend on the terminal width. Tables still fit
the terminal; they take their width from the console, not from line wrapping.
"""

import json
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape

from agile_cli.jsonable import plain_json

console = Console(soft_wrap=True)
# `agile sweep` / `agile bench pipeline --seed ...`: some runs did not finish (each one's line says
# why); the others did, and rerunning the same command resumes the unfinished ones
EXIT_RUNS_FAILED = 3
err_console = Console(stderr=True, soft_wrap=True)


def json_text(value: Any, **options: Any) -> str:
    """`--json` output: standard JSON (`agile_cli.jsonable`: NaN and infinities are null);
    `options` go to json.dumps."""
    return json.dumps(plain_json(value), allow_nan=False, **options)


def print_error(message: str) -> None:
    """The one format of a user-facing error: `error: <message>` on stderr (markup-free)."""
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False)


def fail(message: str, code: int = 2) -> None:
    """Print `error: message` and end the command with `code`."""
    print_error(message)
    raise typer.Exit(code)


def number(value, spec: str = "{:.3f}") -> str:
    """A value as the CLI's tables show it: a number `spec`-formatted, "-" where there is
    none, anything else as it is."""
    if value is None:
        return "-"
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return spec.format(value)
    return str(value)
