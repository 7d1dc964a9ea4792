import os

# Fixed thread counts: the suite must give the same numbers on every run.
os.environ.setdefault("OMP_NUM_THREADS", "1")
import torch  # noqa: E402

torch.set_num_threads(1)


import time  # noqa: E402
from pathlib import Path  # noqa: E402
from types import SimpleNamespace  # noqa: E402

import pytest  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def local_fig6_ci(tmp_path_factory) -> SimpleNamespace:
    """experiments/fig6-ci.toml swept locally, once per session: the CI sweep's own test reads
    it, and the Ray cluster's test compares its runs with it (root, result, seconds)."""
    from typer.testing import CliRunner

    from agile_cli.cli.main import app

    root = tmp_path_factory.mktemp("fig6-ci-local")
    started = time.perf_counter()
    result = CliRunner().invoke(app, ["sweep", str(REPO / "experiments" / "fig6-ci.toml"), "--runs-root", str(root)])
    return SimpleNamespace(root=root, result=result, seconds=time.perf_counter() - started)
