"""The Ray backend's parts that need no cluster (the cluster itself: test_ray_cluster.py):
an address where nothing listens, the failure lines, and the progress display's lines.
Nothing here starts or connects to Ray: `ray.init` is made to fail the test if reached."""

from __future__ import annotations

import io
import socket
from pathlib import Path

import pytest
from rich.console import Console

from agile_cli.cli.progress import RunsProgress
from agile_cli.pipeline import ray_backend
from agile_cli.pipeline.sweep import SweepError

ray = pytest.importorskip("ray", reason="the ray extra is not installed (make test installs it)")


def closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # free once the socket is closed


def test_an_address_where_no_head_listens_is_an_error_at_once(monkeypatch):
    monkeypatch.setattr(ray, "init", lambda *a, **kw: pytest.fail("ray.init reached"))
    address = f"127.0.0.1:{closed_port()}"
    with pytest.raises(SweepError, match=rf"--ray-address {address}: no Ray head answers there \(Connection refused\); "
                                         r"start one with `ray start --head`"):
        with ray_backend.connected(address):
            pass


def test_failure_lines_name_the_node_and_what_to_do():
    crashed = ray_backend.failure_text(ray.exceptions.WorkerCrashedError(), "10.0.0.12")
    assert crashed.startswith("its Ray worker on node 10.0.0.12 died") and "rerun the same command to resume it" in crashed
    denied = PermissionError(13, "Permission denied", "/srv/agile/runs/fig6/dr-s3.log")
    error = ray.exceptions.RayTaskError("run_one", "Traceback ...", denied)
    assert ray_backend.failure_text(error, "10.0.0.13") == "on node 10.0.0.13: /srv/agile/runs/fig6/dr-s3.log: Permission denied"


def test_off_a_terminal_one_line_per_started_and_finished_run(capsys):
    runs = [Path("/r/a-s0"), Path("/r/b-s0"), Path("/r/c-s0")]
    with RunsProgress(3, live=False) as shown:
        shown.event(runs[0], "start", None, 10, "10.0.0.12")
        for epoch in range(1, 4):
            shown.event(runs[0], "start", epoch, 10, "10.0.0.12")  # epochs: no line of their own
        shown.event(runs[1], "resume", None, 10)
        assert shown.running[runs[0]]["epochs"] == 3
        shown.finished(runs[0], "[1/3] /r/a-s0: start -> finished")
    assert capsys.readouterr().out.splitlines() == [
        "started /r/a-s0: start on 10.0.0.12", "started /r/b-s0: resume", "[1/3] /r/a-s0: start -> finished"]


def test_the_live_panel_counts_runs_done_running_queued_and_shows_epochs():
    shown = RunsProgress(3, live=False)
    shown.event(Path("/r/a-s0"), "start", 7, 10, "10.0.0.12")
    # a console of its own, 100 columns wide: at the terminal's width (COLUMNS=40) Rich elides the node
    wide = Console(width=100, file=io.StringIO())
    wide.print(shown._panel())
    text = wide.file.getvalue()
    assert "runs: 0 done, 1 running, 2 queued" in text and "a-s0" in text and "7 / 10" in text and "10.0.0.12" in text
