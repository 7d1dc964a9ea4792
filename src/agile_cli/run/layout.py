"""The file names of a run directory, defined once (see `run.run` for the whole layout),
the run layer's error and the one check that a folder is a run. Nothing heavy is imported:
listing runs and the CLI's first checks read this without loading torch or MuJoCo."""

from pathlib import Path

from agile_cli.errors import AgileError

POLICY_FILE = "policy.pt"  # a stage's final policy (train/, curriculum/)
INCOMPLETE_FILE = "INCOMPLETE.json"  # a curriculum that never reached its last terrain ...
INCOMPLETE_POLICY_FILE = "policy-incomplete.pt"  # ... and its policy, never taken for a finished one
COMPOSITE_FILE = "composite.pt"  # mirror/: the composite controller's payload
MANIFEST_FILE = "manifest.json"
CONFIG_FILE = "config.toml"
LOCK_FILE = ".lock"  # held by the one process writing into the run (run.lock)


class RunError(AgileError):
    """A run (or a set of runs) cannot be started, resumed, read or used as asked; the
    message says which run and why."""


def require_run_dir(path: Path, *, manifest: bool = False) -> Path:
    """`path` if it is a run directory (its config.toml, and its manifest.json if asked);
    RunError naming what is missing otherwise."""
    path = Path(path)
    for name, needed in ((CONFIG_FILE, True), (MANIFEST_FILE, manifest)):
        if needed and not (path / name).is_file():
            raise RunError(f"{path}: not a run directory (no {name})")
    return path
