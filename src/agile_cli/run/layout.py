"""The file names of a run directory, defined once (see `run.run` for the whole layout).
No imports: listing runs reads these without loading torch."""

POLICY_FILE = "policy.pt"  # a stage's final policy (train/, curriculum/)
INCOMPLETE_FILE = "INCOMPLETE.json"  # a curriculum that never reached its last terrain ...
INCOMPLETE_POLICY_FILE = "policy-incomplete.pt"  # ... and its policy, never taken for a finished one
COMPOSITE_FILE = "composite.pt"  # mirror/: the composite controller's payload
MANIFEST_FILE = "manifest.json"
CONFIG_FILE = "config.toml"
LOCK_FILE = ".lock"  # held by the one process writing into the run (run.lock)
