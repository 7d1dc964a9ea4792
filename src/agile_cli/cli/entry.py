"""The `agile` console script. Ctrl-C (or SIGTERM) while the CLI is still loading (imports
take a moment on a busy machine) ends with exit code 130 (143) and one line, as later on.
The imports run with Ctrl-C held (`interrupts_held`): a library that swallows an
interrupt during its own import (a bare `except:`) cannot make it vanish. After them, a stop
before the command group's own handling begins (Typer builds its click commands first) or
after it ends is caught here, so no moment of a run ends in a traceback."""

import sys


def main() -> None:
    try:
        from agile_cli.interrupts import interrupted_exit_code, interrupts_held, sigterm_as_interrupt

        with interrupts_held():
            from agile_cli.cli.main import app
        with sigterm_as_interrupt():
            app()
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        sys.exit(interrupted_exit_code())
