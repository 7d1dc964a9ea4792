"""The `agile` console script. Ctrl-C (or SIGTERM) while the CLI is still loading (imports
take a moment on a busy machine) ends with exit code 130 (143) and one line, as later on.
The imports run with Ctrl-C held (`interrupts_held`): a library that swallows an
interrupt during its own import (a bare `except:`) cannot make it vanish."""

import sys


def main() -> None:
    try:
        from agile_cli.interrupts import interrupted_exit_code, interrupts_held

        with interrupts_held():
            from agile_cli.cli.main import app
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        sys.exit(interrupted_exit_code())
    app()
