"""The CLI's consoles, shared by every command.

Printed lines are never wrapped (`soft_wrap`): status lines, paths and `--json` output are
read by scripts and tests, so they must not depend on the terminal width. Tables still fit
the terminal; they take their width from the console, not from line wrapping.
"""

from rich.console import Console

console = Console(soft_wrap=True)
err_console = Console(stderr=True, soft_wrap=True)
