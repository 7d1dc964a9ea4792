"""Tests for agile_cli.tracking.manifest: atomic writes, code identity, manifest, metrics log."""

import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from agile_cli.tracking import manifest
from agile_cli.tracking.manifest import (
    MetricsLog,
    RunFileError,
    RunManifest,
    code_version,
    config_hash,
    git_info,
    write_json_atomic,
)


def leftover_temp_files(directory: Path) -> list[Path]:
    return [p for p in directory.iterdir() if p.name.endswith(".tmp")]


# --- atomic writes ------------------------------------------------------------


def test_write_json_atomic_writes_json(tmp_path):
    path = tmp_path / "a.json"
    write_json_atomic(path, {"x": [1, 2], "y": None})
    assert json.loads(path.read_text()) == {"x": [1, 2], "y": None}
    assert leftover_temp_files(tmp_path) == []


@pytest.mark.parametrize("failing", ["replace", "fsync"])
def test_write_json_atomic_keeps_old_file_when_write_fails(tmp_path, monkeypatch, failing):
    path = tmp_path / "a.json"
    write_json_atomic(path, {"version": 1})

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(os, failing, boom)
    with pytest.raises(OSError, match="disk full"):
        write_json_atomic(path, {"version": 2})
    monkeypatch.undo()

    assert json.loads(path.read_text()) == {"version": 1}
    assert leftover_temp_files(tmp_path) == []


# --- hashes and code identity -------------------------------------------------


def test_config_hash_is_canonical():
    a = config_hash({"ppo": {"lr": 3e-4, "epochs": 5}, "seed": 1})
    b = config_hash({"seed": 1, "ppo": {"epochs": 5, "lr": 3e-4}})
    assert a == b
    assert len(a) == 16 and int(a, 16) >= 0
    assert config_hash({"seed": 2, "ppo": {"epochs": 5, "lr": 3e-4}}) != a


def git(repo: Path, *args: str) -> str:
    command = ["git", "-C", str(repo), *args]
    done = subprocess.run(command, check=True, capture_output=True, text=True)
    return done.stdout


@pytest.fixture
def repo(tmp_path, monkeypatch):
    """A git repository with one commit, isolated from the user's git configuration."""
    monkeypatch.setenv("GIT_CONFIG_GLOBAL", os.devnull)
    monkeypatch.setenv("GIT_CONFIG_NOSYSTEM", "1")
    for role in ("AUTHOR", "COMMITTER"):
        monkeypatch.setenv(f"GIT_{role}_NAME", "Test")
        monkeypatch.setenv(f"GIT_{role}_EMAIL", "test@example.com")
    repo = tmp_path / "repo"
    repo.mkdir()
    git(repo, "init", "-q")
    (repo / "train.py").write_text("print('v1')\n")
    git(repo, "add", "train.py")
    git(repo, "commit", "-q", "-m", "init")
    return repo


def test_git_info_of_clean_checkout(repo):
    commit = git(repo, "rev-parse", "HEAD").strip()
    assert git_info(repo) == {"commit": commit, "dirty": False}


def test_untracked_files_do_not_make_checkout_dirty(repo):
    (repo / "runs").mkdir()
    (repo / "runs" / "metrics.jsonl").write_text("{}\n")
    assert git_info(repo)["dirty"] is False


def test_git_info_of_dirty_checkout(repo):
    commit = git(repo, "rev-parse", "HEAD").strip()
    (repo / "train.py").write_text("print('v2')\n")
    assert git_info(repo) == {"commit": commit, "dirty": True}


def test_git_info_outside_a_repository(tmp_path):
    assert git_info(tmp_path) == {"commit": None, "dirty": None}


def test_git_info_without_git_installed(repo, monkeypatch):
    monkeypatch.setenv("PATH", "")  # `git` can no longer be found
    assert git_info(repo) == {"commit": None, "dirty": None}


def test_code_version_is_the_hash_of_the_package_sources(tmp_path, monkeypatch):
    package = tmp_path / "agile_cli"
    (package / "rl").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "rl" / "ppo.py").write_text("LR = 1e-3\n")
    monkeypatch.setattr(manifest, "PACKAGE_DIR", package)

    first = code_version()
    assert first.startswith("agile-cli-") and "-src-" in first
    assert code_version() == first
    (tmp_path / "README.md").write_text("docs change nothing")
    assert code_version() == first

    (package / "rl" / "ppo.py").write_text("LR = 3e-4\n")
    assert code_version() != first


def test_package_versions_reports_missing_packages(monkeypatch):
    monkeypatch.setattr(manifest, "TRACKED_DISTRIBUTIONS", ("torch", "no-such-distribution-xyz"))
    versions = manifest.package_versions()
    assert set(versions) == {"python", "torch", "no-such-distribution-xyz"}
    assert versions["no-such-distribution-xyz"] == "not installed"
    assert versions["torch"] != "not installed"


def test_host_info():
    host = manifest.host_info()
    assert host["cpu_count"] >= 1
    assert 1 <= host["usable_cpus"] <= host["cpu_count"]
    assert host["hostname"] and host["machine"]
    assert isinstance(host["cpu_model"], str) and host["cpu_model"]


def test_cpu_model_reads_the_model_name_or_falls_back(monkeypatch, tmp_path):
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC 7B13\n")
    real_open = open
    monkeypatch.setattr("builtins.open", lambda path, *a, **k: real_open(cpuinfo if path == "/proc/cpuinfo" else path, *a, **k))
    assert manifest.cpu_model() == "AMD EPYC 7B13"
    cpuinfo.write_text("processor\t: 0\nmodel name\t:\n")  # an empty name is no name
    monkeypatch.setattr(manifest.platform, "processor", lambda: "")
    assert manifest.cpu_model() == manifest.platform.machine()


# --- the manifest -------------------------------------------------------------


def make_manifest() -> RunManifest:
    return RunManifest.create(
        run_id="run-1",
        command_line=["agile", "train", "--seed", "7"],
        config={"seed": 7, "ppo": {"lr": 3e-4}},
        seed=7,
        threads={"torch_intra_op": 1, "mujoco": 1},
    )


def test_manifest_create_fills_metadata():
    m = make_manifest()
    assert m.config_hash == config_hash({"seed": 7, "ppo": {"lr": 3e-4}})
    assert m.code_version == code_version()
    assert m.versions["python"] and "torch" in m.versions
    assert m.status == "running" and m.end_time is None and m.stages == {}
    assert m.start_time.endswith("+00:00")


def test_manifest_save_load_round_trip(tmp_path):
    m = make_manifest()
    m.stages["train"] = {"inputs_hash": "abc"}
    m.finish("interrupted")
    path = tmp_path / "manifest.json"
    m.save(path)
    loaded = RunManifest.load(path)
    assert loaded == m
    assert loaded.status == "interrupted" and loaded.end_time is not None


def test_manifest_load_errors_name_the_file(tmp_path):
    path = tmp_path / "manifest.json"
    with pytest.raises(RunFileError, match="manifest.json: run manifest not found"):
        RunManifest.load(path)

    make_manifest().save(path)
    text = path.read_text()
    path.write_text(text[: len(text) // 2])  # torn by hand: atomic saves never do this
    with pytest.raises(RunFileError, match=re.escape(f"{path}: run manifest is not readable JSON")):
        RunManifest.load(path)

    data = json.loads(text)
    del data["seed"]
    path.write_text(json.dumps(data))
    expected = re.escape(f"{path}: run manifest has unexpected content")
    with pytest.raises(RunFileError, match=expected) as info:
        RunManifest.load(path)
    assert "seed" in str(info.value)


# --- the metrics log ----------------------------------------------------------


def test_metrics_log_appends_and_reads(tmp_path):
    path = tmp_path / "metrics.jsonl"
    log = MetricsLog(path)
    assert MetricsLog.read(path) == []
    log.append({"epoch": 0, "reward": 1.5})
    log.append({"epoch": 1, "reward": float("nan")})
    records = MetricsLog.read(path)
    assert records[0] == {"epoch": 0, "reward": 1.5}
    assert records[1]["epoch"] == 1 and records[1]["reward"] != records[1]["reward"]  # NaN
    assert path.read_text().count("\n") == 2


def test_metrics_log_requires_an_integer_epoch(tmp_path):
    log = MetricsLog(tmp_path / "metrics.jsonl")
    for bad in ({"reward": 1.0}, {"epoch": "3"}, {"epoch": 1.0}):
        with pytest.raises(ValueError, match="epoch"):
            log.append(bad)
    assert MetricsLog.read(log.path) == []


def test_metrics_log_ignores_torn_last_line(tmp_path):
    path = tmp_path / "metrics.jsonl"
    log = MetricsLog(path)
    log.append({"epoch": 0})
    log.append({"epoch": 1})
    with open(path, "ab") as f:
        f.write(b'{"epoch": 2, "rew')  # what a SIGKILL mid-write leaves
    assert MetricsLog.read(path) == [{"epoch": 0}, {"epoch": 1}]

    # Reopening cuts the torn fragment so the next record starts on a fresh line.
    MetricsLog(path).append({"epoch": 2})
    assert MetricsLog.read(path) == [{"epoch": 0}, {"epoch": 1}, {"epoch": 2}]


def test_metrics_log_reports_corruption_in_the_middle(tmp_path):
    path = tmp_path / "metrics.jsonl"
    path.write_text('{"epoch": 0}\n{"epoch": 1, oops\n{"epoch": 2}\n')
    with pytest.raises(RunFileError, match=re.escape(f"{path}:2: corrupt metrics record")):
        MetricsLog.read(path)
    path.write_text('{"epoch": 0}\n[1, 2]\n')
    expected = re.escape(f"{path}:2: metrics record is not a JSON object")
    with pytest.raises(RunFileError, match=expected):
        MetricsLog.read(path)
    with pytest.raises(RunFileError, match="metrics log not found"):
        MetricsLog.read(tmp_path / "missing.jsonl")


def test_metrics_log_truncate_after(tmp_path):
    path = tmp_path / "metrics.jsonl"
    log = MetricsLog(path)
    for epoch in range(6):
        log.append({"epoch": epoch, "loss": 1.0 / (epoch + 1)})
    with open(path, "ab") as f:
        f.write(b'{"epoch": 6')  # torn line of the killed run

    assert MetricsLog.truncate_after(path, 3) == 2
    assert [r["epoch"] for r in MetricsLog.read(path)] == [0, 1, 2, 3]
    assert path.read_bytes().endswith(b"\n")
    assert leftover_temp_files(tmp_path) == []

    # Training resumes and logs on after the kept records.
    MetricsLog(path).append({"epoch": 4, "loss": 0.2})
    assert [r["epoch"] for r in MetricsLog.read(path)] == [0, 1, 2, 3, 4]


def test_metrics_log_survives_sigkill(tmp_path):
    path = tmp_path / "metrics.jsonl"
    script = textwrap.dedent(
        f"""
        import os, signal
        from agile_cli.tracking.manifest import MetricsLog
        log = MetricsLog({str(path)!r})
        for epoch in range(5):
            log.append({{"epoch": epoch}})
        os.kill(os.getpid(), signal.SIGKILL)
        """
    )
    env = {**os.environ, "PYTHONPATH": str(Path(manifest.__file__).parents[2])}
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True)
    assert done.returncode == -9
    assert [r["epoch"] for r in MetricsLog.read(path)] == [0, 1, 2, 3, 4]
