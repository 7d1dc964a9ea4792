"""The `agile` console script. Ctrl-C while the CLI is still loading (imports take a
moment on a busy machine) ends with exit code 130 and one line, like Ctrl-C later on."""

import sys


def main() -> None:
    try:
        from agile_cli.cli.main import app
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        sys.exit(130)
    app()
