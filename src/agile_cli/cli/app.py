"""The `agile` Typer app and the one place where errors become exit codes (`AgileGroup`).
The commands live in the command files beside it; `cli/main.py` registers them.
"""

from __future__ import annotations

import errno
import os
import signal
import sys
from typing import Annotated

import typer
from typer._click import exceptions as click_exceptions
from typer.exceptions import Abort
from typer.core import TyperGroup

from agile_cli.cli.console import console, err_console, print_error
from agile_cli.errors import AgileError
from agile_cli.interrupts import interrupted_exit_code, sigterm_as_interrupt


EXIT_DONE, EXIT_BUG, EXIT_USER_ERROR = 0, 1, 2  # interrupted: `interrupted_exit_code()`, 130 or 143
EXIT_CODES = ("Exit codes: 0 done, 2 user error (one `error:` line), 3 some runs of a sweep or multi-seed bench did "
              "not finish (the others did; a line per failed run says why; rerun to resume them), 130 interrupted "
              "by Ctrl-C and 143 by SIGTERM (a training checkpoints first and says how to continue), 141 its output "
              "pipe closed (`| head`), 1 a bug (a traceback: please report it).")
# The file-system errors a user causes and fixes (a folder that cannot be made there, e.g. under
# /proc; a read-only or full disk, no permission, a
# file named where a folder belongs or the other way round): one line, with what it means
USER_ERRNOS = {errno.ENOENT: None, errno.EROFS: None, errno.EACCES: None, errno.EPERM: None, errno.ENOSPC: None, errno.EDQUOT: None,
               errno.EEXIST: "a file is in the way of a folder", errno.ENOTDIR: "a part of this path is a file, not a folder",
               errno.EISDIR: "a folder, where a file is expected"}


class AgileGroup(TyperGroup):
    """The `agile` command group: the one place where errors become exit codes.

    A user-facing error (`AgileError`, a bad option value, a read-only or full disk) is one
    `error: ...` line and exit code 2; Ctrl-C is one `interrupted` line and 130, SIGTERM the
    same with 143 (`interrupts.sigterm_as_interrupt`); a closed output pipe (`agile train | head`)
    stops the command with 141, as SIGPIPE would; anything else is a bug and keeps its
    traceback (exit 1)."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except AgileError as e:
            print_error(str(e))
            raise typer.Exit(EXIT_USER_ERROR) from None
        except KeyboardInterrupt:
            err_console.print("interrupted", highlight=False)
            raise typer.Exit(interrupted_exit_code()) from None
        except BrokenPipeError:
            # the reader went away; further writes (and the flush at exit) go nowhere instead of
            # failing again. A training stopped here after its epoch's checkpoint (`pipeline.runs`).
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            err_console.print("stopped: the output pipe was closed", highlight=False)
            raise typer.Exit(128 + signal.SIGPIPE) from None
        except OSError as e:
            if e.errno not in USER_ERRNOS or e.filename is None:
                raise
            hint = USER_ERRNOS[e.errno]
            print_error(f"{e.filename}: {e.strerror}" + (f" ({hint})" if hint else ""))
            raise typer.Exit(EXIT_USER_ERROR) from None

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        # Typer would draw a usage error as a boxed panel: here it is one `error:` line like every other
        try:
            with sigterm_as_interrupt():
                code = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except click_exceptions.NoArgsIsHelpError as e:  # the help is already printed, by the error itself
            code = e.exit_code
        except click_exceptions.UsageError as e:
            hint = f" (see `{e.ctx.command_path} --help`)" if e.ctx is not None else ""
            print_error(e.format_message().replace("Value error, ", "") + hint)
            code = EXIT_USER_ERROR
        except click_exceptions.ClickException as e:
            print_error(e.format_message())
            code = e.exit_code
        except Abort:  # Ctrl-C or end of input at a prompt
            err_console.print("interrupted", highlight=False)
            code = interrupted_exit_code()
        code = code if isinstance(code, int) else EXIT_DONE
        if standalone_mode:
            sys.exit(code)
        return code


app = typer.Typer(
    name="agile",
    cls=AgileGroup,
    help="Learn fast, agile quadruped locomotion (Unitree A1) in MuJoCo with PPO, reproducibly.",
    epilog=EXIT_CODES,
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
)


def _print_version(requested: bool) -> None:
    if requested:
        from importlib import metadata

        console.print(f"agile-cli {metadata.version('agile-cli')}", highlight=False)
        raise typer.Exit(EXIT_DONE)


@app.callback()
def _options(
    version: Annotated[bool, typer.Option("--version", callback=_print_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
) -> None:
    """Learn fast, agile quadruped locomotion (Unitree A1) in MuJoCo with PPO, reproducibly."""
