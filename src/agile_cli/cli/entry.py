"""The `agile` console script (and `python -m agile_cli.cli.entry`, as sweeps start their
children). Ctrl-C (or SIGTERM) while the CLI is still loading (imports take a moment on a busy
machine) ends with exit code 130 (143) and one line, as later on. The imports run with Ctrl-C
held (`interrupts_held`): a library that swallows an interrupt during its own import (a bare
`except:`) cannot make it vanish. A stop after them but outside the command group's own
handling (while Typer builds its click commands, or after the group has answered) is caught
here too."""

import sys

from agile_cli.interrupts import interrupted_exit_code, interrupts_held, sigterm_as_interrupt  # the standard library only


def main() -> None:
    try:
        with sigterm_as_interrupt():  # SIGTERM is a KeyboardInterrupt from here to the end
            with interrupts_held():
                from agile_cli.cli.main import app
            app()
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        sys.exit(interrupted_exit_code())


if __name__ == "__main__":
    main()
