"""Every command, walked through the bad inputs a user can give: one `error:` line, exit
code 2, never a traceback (issue: one error model); Ctrl-C is exit code 130, a second
writer of a run is refused, a read-only disk is one line (issue 18)."""

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agile_cli.cli.main import app
from agile_cli.pipeline import runs
from agile_cli.rl.config import resolve_config


@pytest.fixture(scope="module")
def bad(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad")
    (root / "a-file").write_text("not a run\n")
    (root / "damaged").mkdir()
    (root / "damaged" / "config.toml").write_text("not = [toml\n")
    (root / "bad.toml").write_text("x = [\n")
    (root / "unknown.toml").write_text('preset = "smoke"\n[ppo]\nnope = 1\n[pipeline]\nrun_dir = "x"\n')
    (root / "types.toml").write_text('[env]\nnum_envs = "many"\n')
    run = root / "run"
    runs.start_training(resolve_config("smoke", overrides=["env.threads=2", "torch_threads=1", "epochs=2"], seed=0), run)
    broken = root / "broken-policy"
    shutil.copytree(run, broken)
    policy = broken / "train" / "policy.pt"
    policy.write_bytes(policy.read_bytes()[:200])
    cut = root / "cut-mcap"
    shutil.copytree(run, cut)
    log = cut / "rollouts.mcap"
    log.write_bytes(log.read_bytes()[:40])
    # stopped after its first epoch (a time budget of 0 s: what Ctrl-C leaves), train stage not complete
    runs.start_training(resolve_config("smoke", overrides=["env.threads=2", "torch_threads=1", "epochs=40"], seed=0),
                        root / "interrupted", time_budget_s=0.0)
    # the composite controller's results in the evaluate folder (as `agile pipeline` leaves them)
    evaluated = root / "composite-evaluated"
    shutil.copytree(run, evaluated)
    (evaluated / "evaluate").mkdir()
    (evaluated / "evaluate" / "metrics.json").write_text(json.dumps({"context": {"controller": "composite"}}))
    # from a tour of the CLI (2026-12-15): each of these was a traceback or went ahead
    (root / "latin.toml").write_bytes(b"\xff\xfe[sweep]\n")
    damaged_manifest = root / "bad-manifest"
    shutil.copytree(run, damaged_manifest)
    (damaged_manifest / "manifest.json").write_text("{not json")
    no_epoch = root / "no-epoch"
    shutil.copytree(run, no_epoch)
    with open(no_epoch / "metrics.jsonl", "a") as f:
        f.write('{"mean_reward": 0.1}\n')
    export_file = root / "export-file"
    shutil.copytree(run, export_file)
    (export_file / "export").write_text("a file where the stage's folder goes\n")
    # a pipeline file edited after its run started (seed 0 -> 5): the run is not silently continued
    (root / "edited.toml").write_text(f'preset = "smoke"\nseed = 5\nepochs = 2\ntorch_threads = 1\n[env]\nthreads = 2\n'
                                      f'[pipeline]\nrun_dir = "{run}"\nstages = ["train"]\n')
    return root


CASES = [
    # (command line with {root}, what the error line must name)
    ("train --config {root}/bad.toml", "not valid TOML"),
    ("train --config {root}/unknown.toml", "ppo.nope"),
    ("train --config {root}/types.toml", "env.num_envs"),
    ("train --config {root}/missing.toml", "not found"),
    ("train --preset smoke --run-dir {root}/a-file", "not a directory"),
    ("train --preset nope", "--preset"),
    ("train --preset smoke --set ppo.clip", "expected section.key=value"),
    ("train --resume {root}/missing", "not a run directory"),
    ("train --resume {root}/a-file", "not a run directory"),
    ("train --resume {root}/damaged", "unreadable run config"),
    ("curriculum {root}/damaged", "unreadable run config"),
    ("runs show {root}/damaged", "manifest"),
    ("runs compare {root}/missing {root}/run", "not a run directory"),
    ("runs plot {root}/damaged", "no epoch logged"),
    ("runs plot {root}/run --metric nope", "no run has nope"),
    ("runs list {root}/a-file", "not a folder"),
    ("evaluate {root}/damaged", "unreadable run config"),
    ("evaluate {root}/broken-policy --quick", "truncated"),
    ("evaluate {root}/run --only nope", "unknown experiment"),
    ("impact-test {root}/damaged", "train stage"),
    ("mirror {root}/run", "impact-test stage"),
    ("evaluate-symmetry {root}/run", "mirror stage"),
    ("export-controller {root}/damaged", "not a run directory"),
    ("export-controller {root}/broken-policy --format tflite", "--format"),
    ("symmetry-report {root}/nothing-here/*", "no run directory matches"),
    ("symmetry-report {root}/damaged", "not a run directory"),
    ("sweep {root}/bad.toml", "not valid TOML"),
    ("sweep {root}/missing.toml", "not found"),
    ("pipeline {root}/bad.toml", "not valid TOML"),
    ("pipeline {root}/unknown.toml", "ppo.nope"),
    ("pipeline {root}/types.toml", "[pipeline]"),
    ("pipeline {root}/missing.toml", "not found"),
    ("bench peer --budget-s 1 --learner ppo2", "--learner"),
    ("bench pipeline --keep-finished", "--keep-finished"),
    ("bench pipeline --ray-address 127.0.0.1:6379", "--ray-address: give the seeds"),
    ("bench peer --budget-s 1 --learner agile --set ppo.clip", "expected section.key=value"),
    # issue 18: inputs that ended in a traceback, in a silent fallback or in the wrong action
    ("train --preset smoke --seed -1 --run-dir {root}/negative-seed", "--seed"),
    ("train --preset smoke --set ppo.minibatches=1000 --run-dir {root}/minibatches", "ppo.minibatches: 1000 minibatches"),
    ("train --preset smoke --symmetry sideways", "--symmetry"),
    ("train --preset smoke --seed 7 --run-dir {root}/run", "seed 0 -> 7"),
    ("train --resume {root}/run --force", "--force starts a run over and --resume continues one"),
    ("pipeline {root}/edited.toml", "seed 0 -> 5"),
    ("train --resume {root}/run --set epochs=3", "--resume continues RUN with its own config"),
    ("evaluate {root}/run --quick --envs-per-command 0", "--envs-per-command"),
    ("evaluate {root}/run --quick --envs-per-command -3", "--envs-per-command"),
    ("evaluate {root}/run --quick --speed 7", "--speed"),
    ("evaluate {root}/run --speed 1", "--speed: goes with --quick"),
    ("evaluate {root}/run --quick --controller bogus", "--controller"),
    ("evaluate {root}/run --quick --controller composite", "mirror stage"),
    ("evaluate {root}/run --quick --robot {root}/nowhere.xml", "nowhere.xml: robot description not found"),
    ("evaluate {root}/run --robot {root}/bad.toml", "bad.toml: not a valid MJCF file"),
    ("evaluate {root}/run --controller composite", "mirror stage"),
    ("evaluate {root}/composite-evaluated --controller policy", "holds the composite controller's results"),
    ("export-controller {root}/interrupted", "has not finished its train stage"),
    ("runs list {root} --status bogus", "--status"),
    ("runs list {root} --preset huge", "--preset"),
    ("play {root}/run --terrain moon", "--terrain"),
    # from a tour of the CLI: paths where a folder or a file is expected, unreadable files,
    # seeds and numbers that are not settings, a run whose manifest is damaged
    ("runs plot {root}/run --out {root}/a-file/curves.png", "a-file: File exists (a file is in the way of a folder)"),
    ("runs plot {root}/run --out {root}/curves.xyz", "the suffix chooses the image format"),
    ("runs plot {root}/no-epoch", "without a whole epoch number"),
    ("runs list {root}/missing", "folder not found"),
    ("runs compare {root}/run", "two or more runs"),
    ("runs compare {root}/run {root}/bad-manifest", "bad-manifest/manifest.json: run manifest is not readable JSON"),
    ("symmetry-report {root}/run --out {root}/a-file", "a-file: File exists (a file is in the way of a folder)"),
    ("symmetry-report {root}/run --out /proc/agile-figures", "/proc/agile-figures: No such file or directory"),
    ("symmetry-report {root}/run --csv {root}/damaged --out {root}/figures", "damaged: Is a directory (a folder, where a file is expected)"),
    ("symmetry-report {root}/no-epoch", "without a whole epoch number"),
    ("sweep {root}/damaged", "a folder, not a"),
    ("sweep {root}/a-file/sweep.toml", "a part of the path is a file"),
    ("sweep {root}/latin.toml", "not UTF-8"),
    ("train --preset smoke --set ppo.learning_rate=inf --run-dir {root}/inf-lr", "ppo.learning_rate"),
    ("impact-test {root}/run --seed -1", "seed"),
    ("impact-test {root}/run --interval-s inf", "interval_s"),
    ("impact-test {root}/bad-manifest", "bad-manifest/manifest.json"),
    ("curriculum {root}/bad-manifest", "bad-manifest/manifest.json"),
    ("mirror {root}/run --band nan", "--band"),
    ("evaluate-symmetry {root}/run --v-max nan", "--v-max"),
    ("evaluate-symmetry {root}/run --seed -1", "--seed"),
    ("export-controller {root}/bad-manifest", "bad-manifest/manifest.json"),
    ("export-controller {root}/export-file", "export-file/export"),
]


@pytest.mark.parametrize("command, names", CASES, ids=[c for c, _ in CASES])
def test_bad_input_gives_one_error_line(bad, command, names):
    result = CliRunner().invoke(app, command.format(root=bad).split())
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output and isinstance(result.exception, SystemExit)
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and names in result.output, result.output


def test_env_copies_beyond_the_memory_are_refused_before_the_run_is_written(bad, monkeypatch):
    """100 randomized copies of the 6 MB rough-terrain model (~0.6 GB) on a machine said to
    have 0.1 GB: one error line, and no half-made run to trip over when retrying."""
    from agile_cli.env import batched

    monkeypatch.setattr(batched, "available_memory_bytes", lambda: 100_000_000)
    run_dir = bad / "too-big"
    result = CliRunner().invoke(app, ["train", "--preset", "smoke", "--set", "env.terrain=rough", "--set",
                                      "env.num_envs=100", "--run-dir", str(run_dir)])
    assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "env.num_envs: 100 randomized copies of the 'rough' model" in errors[0], result.output
    assert not (run_dir / "manifest.json").exists()


def test_a_log_cut_by_a_kill_is_read_as_far_as_it_goes(bad):
    """A truncated MCAP is not bad input: the report reads what is there."""
    result = CliRunner().invoke(app, ["symmetry-report", str(bad / "cut-mcap"), "--out", str(bad / "figures"), "--json"])
    assert "Traceback" not in result.output and result.exit_code in (0, 2), result.output


# ----------------------------------------------------------------------------- issue 18
def test_a_refused_config_leaves_no_run_directory(bad):
    for args in (["--seed", "-1"], ["--set", "ppo.minibatches=1000"]):
        run_dir = bad / f"refused{args[0]}"
        result = CliRunner().invoke(app, ["train", "--preset", "smoke", *args, "--run-dir", str(run_dir)])
        assert result.exit_code == 2 and not run_dir.exists(), result.output


def test_ppo_never_drops_a_remainder_of_the_batch():
    """The config refuses such a split first; PPO itself checks it too."""
    from agile_cli.rl.ppo import minibatch_size

    assert minibatch_size(256, 4) == 64
    with pytest.raises(ValueError, match="do not split a batch of 5"):
        minibatch_size(5, 2)


def test_same_config_continues_an_existing_run_dir(bad):
    """`--run-dir X` with X's own config continues X (here: already complete) instead of failing."""
    result = CliRunner().invoke(app, ["train", "--preset", "smoke", "--set", "env.threads=2", "--set", "torch_threads=1",
                                      "--set", "epochs=2", "--run-dir", str(bad / "run")])
    assert result.exit_code == 0, result.output
    assert "already complete with the same config" in result.output and "--force starts the run over" in result.output


def test_force_removes_everything_of_the_old_run(tmp_path):
    run_dir = tmp_path / "run"
    args = ["train", "--preset", "smoke", "--set", "epochs=1", "--set", "torch_threads=1", "--run-dir", str(run_dir)]
    assert CliRunner().invoke(app, args).exit_code == 0
    (run_dir / "tb").mkdir()
    (run_dir / "tb" / "events.out.tfevents.old").write_text("old curve")
    (run_dir / "evaluate").mkdir()
    (run_dir / "notes-of-the-old-run.txt").write_text("old")
    result = CliRunner().invoke(app, [*args, "--force"])
    assert result.exit_code == 0, result.output
    assert not (run_dir / "tb").exists() and not (run_dir / "evaluate").exists()
    assert not (run_dir / "notes-of-the-old-run.txt").exists()
    assert (run_dir / "train" / "COMPLETE.json").exists()


def test_off_a_terminal_every_epoch_is_one_plain_line(tmp_path):
    result = CliRunner().invoke(app, ["train", "--preset", "smoke", "--set", "epochs=3", "--set", "torch_threads=1",
                                      "--run-dir", str(tmp_path / "r")])
    assert result.exit_code == 0, result.output
    lines = [line for line in result.output.splitlines() if line.startswith("epoch=")]
    assert [line.split()[0] for line in lines] == ["epoch=0", "epoch=1", "epoch=2"], result.output


def test_help_shows_bracketed_words_and_the_exit_codes():
    def text(args):  # the help's words, without the panels' frames and line breaks
        return " ".join(CliRunner().invoke(app, args).output.replace("│", " ").split())

    assert "a training config plus a [pipeline] table" in text(["pipeline", "--help"])
    top = text(["--help"])
    assert "130 interrupted" in top and "2 user error" in top and "1 a bug" in top


def test_version():
    from importlib import metadata

    result = CliRunner().invoke(app, ["--version"])
    assert result.exit_code == 0 and result.output.strip() == f"agile-cli {metadata.version('agile-cli')}"


def test_runs_show_json(bad):
    result = CliRunner().invoke(app, ["runs", "show", str(bad / "run"), "--json"])
    assert result.exit_code == 0, result.output
    shown = json.loads(result.output)
    assert shown["manifest"]["seed"] == 0 and shown["stages"]["train"] == "complete"
    assert [r["epoch"] for r in shown["last_epochs"]] == [0, 1]


def test_quick_evaluation_names_its_controller_and_policy_file(bad):
    result = CliRunner().invoke(app, ["evaluate", str(bad / "run"), "--quick", "--json", "--envs-per-command", "1"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.output)
    assert out["controller"] == "policy" and out["source"].endswith("train/policy.pt") and "1.0" in out
    assert set(out["1.0"]) == {"abs_vx_err", "vx_bias", "fall_rate"}


def test_quick_evaluation_runs_the_speeds_asked_for(bad):
    result = CliRunner().invoke(app, ["evaluate", str(bad / "run"), "--quick", "--json", "--envs-per-command", "1",
                                      "--speed", "2.5", "--speed", "-0.5", "--speed", "2.5"])
    assert result.exit_code == 0, result.output
    assert [k for k in json.loads(result.output) if k[0].isdigit() or k[0] == "-"] == ["2.5", "-0.5"]  # in order, once


def test_export_of_an_unfinished_run_is_allowed_only_when_asked_and_then_recorded(bad, tmp_path):
    run = tmp_path / "interrupted"
    shutil.copytree(bad / "interrupted", run)
    result = CliRunner().invoke(app, ["export-controller", str(run), "--format", "pt2", "--allow-incomplete", "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads((run / "export" / "controller.json").read_text())["train_complete"] is False
    listed = json.loads(CliRunner().invoke(app, ["runs", "list", str(tmp_path), "--json"]).output)
    assert listed[0]["stages"]["export"] == "incomplete"


def test_a_missing_export_extra_is_one_line_naming_the_install(bad, tmp_path, monkeypatch):
    import sys

    run = tmp_path / "run"
    shutil.copytree(bad / "run", run)
    monkeypatch.setitem(sys.modules, "onnx", None)  # `import onnx` now fails as if it were not installed
    result = CliRunner().invoke(app, ["export-controller", str(run)])
    assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    assert "pip install 'agile-cli[export]'" in result.output
    assert not (run / "export" / "controller.onnx").exists() and not (run / "export" / "COMPLETE.json").exists()


def test_ctrl_c_during_an_extension_import_is_an_interrupt_not_an_import_error(tmp_path, monkeypatch):
    """An extension interrupted while it initializes raises ImportError (onnxruntime's
    'initialization failed'); the export's import holds Ctrl-C until the import is over."""
    import sys

    from agile_cli.export.controller import import_extra

    (tmp_path / "slow_extension.py").write_text(
        "import os, signal\nos.kill(os.getpid(), signal.SIGINT)\nraise ImportError('initialization failed')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # as at a terminal, even in a background run
    try:
        with pytest.raises(KeyboardInterrupt):
            import_extra("slow_extension")
    finally:
        signal.signal(signal.SIGINT, previous)
        sys.modules.pop("slow_extension", None)


def test_the_cli_starts_without_torch_or_mujoco():
    """`agile --help`, `runs list/show/compare` and error messages must not wait for torch
    (3 s of imports): only the commands that compute import it."""
    import subprocess
    import sys

    code = ("import sys, agile_cli.cli.main; "
            "print(sorted(m for m in ('torch', 'mujoco', 'tensordict', 'torchrl', 'matplotlib') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out


# ----------------------------------------------------------------------------- processes
AGILE = [sys.executable, "-c", "from agile_cli.cli.entry import main; main()"]  # what the console script runs


def _terminal_sigint() -> None:
    """A child as a terminal starts it: SIGINT at its default (a test run in a shell's
    background would hand its children SIGINT ignored, and Ctrl-C could not be tested)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
HOLD_LOCK = ("import sys, time\nfrom agile_cli.run.lock import run_lock\n"
             "with run_lock(sys.argv[1], 'agile train --resume'):\n    print('holding', flush=True)\n    time.sleep(60)\n")


def test_a_second_writer_is_refused_at_once_naming_the_holder(bad, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(bad / "run", run)
    holder = subprocess.Popen([sys.executable, "-c", HOLD_LOCK, str(run)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "holding"
        for command in (["train", "--resume", str(run)], ["curriculum", str(run)], ["impact-test", str(run)],
                        ["evaluate", str(run), "--only", "energy"], ["export-controller", str(run)]):
            result = CliRunner().invoke(app, command)
            assert result.exit_code == 2, (command, result.output)
            assert f"run {run} is in use: pid {holder.pid}" in result.output, result.output
        # readers never block
        assert CliRunner().invoke(app, ["runs", "show", str(run)]).exit_code == 0
        assert CliRunner().invoke(app, ["runs", "list", str(tmp_path)]).exit_code == 0
    finally:
        holder.kill()
        holder.wait()
    # the holder died without releasing: the next writer takes the lock over and says whose it was
    result = subprocess.run([*AGILE, "train", "--resume", str(run)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert f"pid {holder.pid}" in result.stderr and "taking it over" in result.stderr


def test_two_trainings_of_one_run_never_interleave(tmp_path):
    """A second `train --resume` of a run that is training is refused before it touches a
    file; the first goes on, and its metrics stay one epoch per line, in order."""
    run = tmp_path / "run"
    first = subprocess.Popen([*AGILE, "train", "--preset", "smoke", "--set", "epochs=100000", "--set", "torch_threads=1",
                              "--run-dir", str(run)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             preexec_fn=_terminal_sigint)
    try:
        deadline = time.time() + 120
        while not (run / "metrics.jsonl").exists() and time.time() < deadline:  # training, lock held
            time.sleep(0.05)
        second = subprocess.run([*AGILE, "train", "--resume", str(run)], capture_output=True, text=True)
        assert second.returncode == 2 and f"is in use: pid {first.pid}" in second.stderr, second.stderr
        assert first.poll() is None  # still training
    finally:
        first.send_signal(signal.SIGINT)
        out, err = first.communicate(timeout=120)
    assert first.returncode == 130, err
    epochs = [json.loads(line)["epoch"] for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert epochs == list(range(len(epochs))) and epochs


def test_ctrl_c_while_the_cli_loads_is_exit_130_and_one_line(tmp_path):
    """Interrupted during the imports of `agile train` (torch takes seconds): no traceback."""
    proc = subprocess.Popen([*AGILE, "train", "--preset", "smoke", "--run-dir", str(tmp_path / "r")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_terminal_sigint)
    time.sleep(0.4)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (out, err)
    assert "Traceback" not in err and err.strip().splitlines()[-1] == "interrupted", err


STOP_WHILE_TYPER_BUILDS = (
    "import os, signal, typer.main\n"
    "from agile_cli.cli.entry import main\n"
    "build = typer.main.get_command\n"
    "def stopped_while_building(app):\n"
    "    os.kill(os.getpid(), signal.{sig})  # the stop lands after the imports, before the group's handling\n"
    "    return build(app)\n"
    "typer.main.get_command = stopped_while_building\n"
    "main()\n")


@pytest.mark.parametrize("sig, code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_stop_while_typer_builds_the_commands_is_one_line(tmp_path, sig, code):
    """The moment CI once hit (a fast machine: the imports done within 0.4 s, Ctrl-C while Typer
    builds its click commands, outside the group's handling): one line and 130 / 143."""
    proc = subprocess.run([sys.executable, "-c", STOP_WHILE_TYPER_BUILDS.format(sig=sig), "runs", "list"],
                          capture_output=True, text=True, timeout=60, preexec_fn=_terminal_sigint)
    assert proc.returncode == code, proc.stderr
    assert proc.stderr.strip().splitlines() == ["interrupted"], proc.stderr


@contextlib.contextmanager
def read_only(path: Path):
    """`path` made read-only for this process, also as root (who ignores permission bits):
    a read-only bind mount there, a chmod elsewhere."""
    if os.geteuid() != 0:
        modes = {p: p.stat().st_mode for p in [path, *path.rglob("*")]}
        for p in modes:
            p.chmod(modes[p] & ~0o222)
        try:
            yield
        finally:
            for p, mode in modes.items():
                p.chmod(mode)
        return
    try:
        subprocess.run(["mount", "--bind", str(path), str(path)], check=True, capture_output=True)
        subprocess.run(["mount", "-o", "remount,bind,ro", str(path)], check=True, capture_output=True)
    except (OSError, subprocess.CalledProcessError) as e:
        pytest.skip(f"cannot make a read-only directory as root here: {e}")
    try:
        yield
    finally:
        subprocess.run(["umount", str(path)], check=True)


def test_a_read_only_disk_is_one_line_naming_the_path_and_nothing_is_written(bad, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(bad / "run", run)
    (run / ".lock").unlink(missing_ok=True)
    before = sorted(str(p) for p in run.rglob("*"))
    with read_only(tmp_path):
        for command, path in ((["export-controller", str(run)], run),
                              (["train", "--resume", str(run)], run),
                              (["train", "--preset", "smoke", "--run-dir", str(tmp_path / "sub")], tmp_path / "sub"),
                              (["runs", "plot", str(run), "--out", str(tmp_path / "c.png")], tmp_path / "c.png")):
            result = CliRunner().invoke(app, command)
            assert result.exit_code == 2 and "Traceback" not in result.output, (command, result.output)
            errors = [line for line in result.output.splitlines() if line.startswith("error:")]
            assert len(errors) == 1 and str(path) in errors[0] and "Read-only file system" in errors[0], result.output
    assert sorted(str(p) for p in run.rglob("*")) == before and not (tmp_path / "sub").exists()


def test_quick_evaluation_on_other_motors_names_them(bad):
    result = CliRunner().invoke(app, ["evaluate", str(bad / "run"), "--quick", "--json", "--envs-per-command", "1",
                                      "--motor", "a1", "--latency-ms", "20"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)["actuator"] == "a1-20ms"
    refused = CliRunner().invoke(app, ["evaluate", str(bad / "run"), "--quick", "--latency-ms", "25"])
    assert refused.exit_code == 2 and "--latency-ms" in refused.output
    # a latency the 5 ms physics steps cannot make is refused, not rounded (issue 31: 2 ms ran as 0)
    refused = CliRunner().invoke(app, ["evaluate", str(bad / "run"), "--quick", "--latency-ms", "2"])
    errors = [line for line in refused.output.splitlines() if line.startswith("error:")]
    assert refused.exit_code == 2 and "Traceback" not in refused.output, refused.output
    assert len(errors) == 1 and "control.latency_s: 2 ms is not a whole number of physics steps of 5 ms" in errors[0]


def test_quick_evaluation_on_another_robot_description_names_it(bad):
    from agile_cli.robot.description import SECOND_DESCRIPTION

    result = CliRunner().invoke(app, ["evaluate", str(bad / "run"), "--quick", "--json", "--envs-per-command", "1",
                                      "--robot", str(SECOND_DESCRIPTION)])
    assert result.exit_code == 0, result.output
    out = json.loads(result.output)
    assert out["robot"] == str(SECOND_DESCRIPTION.resolve()) and set(out) >= {"0.5", "1.0", "1.5", "actuator"}


def test_a_background_job_keeps_ignoring_ctrl_c():
    """Started with SIGINT ignored (a shell's `cmd &`), the held imports do not turn it back on."""
    from agile_cli.interrupts import interrupts_held

    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with interrupts_held():
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
            os.kill(os.getpid(), signal.SIGINT)  # ignored: nothing raised after the block either
    finally:
        signal.signal(signal.SIGINT, previous)


def test_sigterm_is_an_interrupt_with_exit_code_143_and_stop_requests_keep_an_ignored_ctrl_c_ignored():
    from agile_cli.interrupts import interrupted_exit_code, note_stop_signal, sigterm_as_interrupt, stop_requests

    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt):
        with sigterm_as_interrupt():
            assert interrupted_exit_code() == 130  # nothing came yet: Ctrl-C's code
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1)  # the handler raises at the next bytecode; never reached
    assert interrupted_exit_code() == 143
    seen = []
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with stop_requests(seen.append):
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN  # a background job's Ctrl-C stays ignored
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.1)
        assert seen == [signal.SIGTERM] and interrupted_exit_code() == 143
    finally:
        signal.signal(signal.SIGINT, previous)
        note_stop_signal(None)  # no stop left recorded for later tests
    assert signal.getsignal(signal.SIGTERM) == before  # both blocks put the handlers back


def test_one_stop_delivered_twice_counts_once_and_a_later_one_stops_at_once():
    """`timeout` and Slurm signal a process and then its group; a sweep passes its SIGTERM on:
    the same stop arrives twice within milliseconds and must not skip the epoch's checkpoint."""
    from types import SimpleNamespace

    from agile_cli.rl.runner import REPEAT_STOP_S, Trainer

    trainer = SimpleNamespace(_stop_requested=False, _stop_requested_at=0.0, interrupted=False)
    Trainer._request_stop(trainer, signal.SIGTERM)
    Trainer._request_stop(trainer, signal.SIGTERM)  # the group's copy: nothing more
    assert trainer._stop_requested and trainer.interrupted
    trainer._stop_requested_at -= REPEAT_STOP_S  # a second stop, a second later: now
    with pytest.raises(KeyboardInterrupt):
        Trainer._request_stop(trainer, signal.SIGINT)


def test_a_sigterm_while_the_cli_loads_is_exit_143():
    """SIGTERM during the heavy imports is held until they finish, then stops like Ctrl-C."""
    from agile_cli.interrupts import interrupted_exit_code, interrupts_held, note_stop_signal

    try:
        with pytest.raises(KeyboardInterrupt):
            with interrupts_held():
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.05)  # held: the block runs to its end
                finished = True
        assert finished and interrupted_exit_code() == 143
    finally:
        note_stop_signal(None)


def test_json_output_is_standard_json_even_with_a_diverged_metric(bad, tmp_path):
    """A NaN in metrics.jsonl (a diverged run) is null in `--json`, not the `NaN` that
    jq and strict parsers reject."""
    run = tmp_path / "runs" / "nan-run"
    shutil.copytree(bad / "run", run)
    with open(run / "metrics.jsonl", "a") as f:
        f.write('{"epoch": 2, "mean_reward": NaN, "err_vx": Infinity}\n')

    def reject(constant):
        raise ValueError(f"non-standard JSON constant {constant}")

    for command in (["runs", "list", str(run.parent), "--json"], ["runs", "show", str(run), "--json"]):
        result = CliRunner().invoke(app, command)
        assert result.exit_code == 0, result.output
        assert "NaN" in (run / "metrics.jsonl").read_text() and "NaN" not in result.stdout
        json.loads(result.stdout, parse_constant=reject)
    listed = json.loads(CliRunner().invoke(app, ["runs", "list", str(run.parent), "--json"]).stdout)
    assert listed[0]["final"]["mean_reward"] is None and listed[0]["epochs"] == 3


def test_runs_show_names_the_cpu_and_reads_older_manifests_without_it():
    from agile_cli.cli.runs_cmds import _host

    assert _host({"hostname": "h", "cpu_count": 2, "cpu_model": "AMD EPYC 7B13"}) == "h (2 cpus, AMD EPYC 7B13)"
    assert _host({"hostname": "h", "cpu_count": 2}) == "h (2 cpus)"  # written before the model was recorded


@pytest.mark.parametrize("extra", [["--quick"], ["--only", "rope"], ["--motor", "a1"], ["--latency-ms", "5"]])
def test_transfer_with_a_part_of_the_suite_is_one_error_line(tmp_path, extra):
    result = CliRunner().invoke(app, ["evaluate", str(tmp_path / "missing-run"), "--transfer", *extra])
    assert result.exit_code == 2 and result.output.startswith("error: --transfer:") and "Traceback" not in result.output
    assert len(result.output.strip().splitlines()) == 1
