"""The one base of every error a user can cause and fix (bad input, a missing or damaged
file, a stage run out of order). The CLI catches `AgileError` once, for every command,
and prints its message as a single `error: ...` line with exit code 2; anything else is
a bug and keeps its traceback."""


class AgileError(Exception):
    """A problem the user can fix; the message names the field, file or command."""
