"""`agile bench train --json`: one JSON object on stdout, the epoch lines on stderr, and an
accounting whose parts add up to the wall clock and whose ratios are to the raw rollout."""

import json
import subprocess
import sys

import pytest

AGILE = [sys.executable, "-c", "from agile_cli.cli.entry import main; main()"]


def test_bench_train_json_is_one_object_and_its_accounting_adds_up(tmp_path):
    proc = subprocess.run([*AGILE, "bench", "train", "--preset", "smoke", "--budget-s", "1", "--json",
                           "--run-dir", str(tmp_path / "bench")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert len(proc.stdout.strip().splitlines()) == 1  # nothing else on stdout
    r = json.loads(proc.stdout)
    assert [line.split()[1] for line in proc.stderr.splitlines() if line.startswith("epoch")] == \
        [str(e) for e in range(r["epochs"])]  # one line per epoch, on stderr
    parts = r["per_epoch_s"]
    assert sum(v for k, v in parts.items() if k != "wall") == pytest.approx(parts["wall"], rel=1e-6) or \
        parts["other"] == 0.0
    assert all(parts[k] > 0 for k in ("collect", "update", "log", "checkpoint"))
    samples = r["samples_per_epoch"]
    assert r["raw_samples_per_s"] == pytest.approx(samples / r["raw_rollout_s"])
    assert r["collect_to_raw_ratio"] == pytest.approx(r["raw_rollout_s"] / parts["collect"])
    assert r["end_to_end_to_raw_ratio"] == pytest.approx(r["raw_rollout_s"] / parts["wall"])
    assert r["end_to_end_to_raw_ratio"] < r["collect_to_raw_ratio"]  # the loop does more than collect
    assert set(r["quick"]) == {"0.5", "1.0", "1.5"} and r["threads"]["torch"] >= 1


def test_a_second_bench_on_the_same_folder_is_refused_and_deletes_nothing(tmp_path):
    run = tmp_path / "bench"
    run.mkdir()
    (run / "keep.txt").write_text("the first bench's files\n")
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time\nfrom agile_cli.run.lock import run_lock\n"
                               f"with run_lock({str(run)!r}, 'agile bench train'):\n"
                               "    print('held', flush=True); time.sleep(60)"], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        proc = subprocess.run([*AGILE, "bench", "train", "--preset", "smoke", "--budget-s", "1", "--json",
                               "--run-dir", str(run)], capture_output=True, text=True, timeout=120)
    finally:
        holder.kill()
        holder.wait()
    assert proc.returncode == 2 and proc.stdout == "", proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "is in use" in errors[0]
    assert (run / "keep.txt").exists()


def test_ctrl_c_ends_a_bench_with_130_and_no_figures(tmp_path):
    """A budget the user cut short is not a measurement: no JSON, exit 130 (the time budget
    running out, which stops the same trainer loop, is the normal end of the first test)."""
    import signal
    import time

    proc = subprocess.Popen([*AGILE, "bench", "train", "--preset", "smoke", "--set", "epochs=100000", "--budget-s", "120",
                             "--json", "--run-dir", str(tmp_path / "bench")], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 60
    while not (tmp_path / "bench" / "metrics.jsonl").exists() and time.time() < deadline:
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and out == "", err
    assert err.strip().splitlines()[-1].startswith("interrupted: nothing measured")
