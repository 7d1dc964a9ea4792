"""Tests for agile_cli.run.stages: markers, skipping, staleness, --force, prerequisites."""

import json
import re
from pathlib import Path

import pytest

from agile_cli.run.stages import (
    MARKER_NAME,
    StageError,
    clear_stage,
    inputs_hash,
    mark_complete,
    require_complete,
    run_checkpointed,
    stage_status,
)


class FakeStage:
    """A stage function that writes one file and counts its calls."""

    def __init__(self, content: str = "result") -> None:
        self.content = content
        self.calls = 0

    def __call__(self, stage_dir: Path) -> list[Path]:
        self.calls += 1
        output = stage_dir / "report.json"
        output.write_text(json.dumps({"content": self.content}))
        return [output]


def failing_stage(stage_dir: Path) -> list[Path]:
    (stage_dir / "partial.bin").write_bytes(b"half")
    raise RuntimeError("simulator diverged")


# --- inputs_hash --------------------------------------------------------------


def test_inputs_hash_of_config_pieces():
    a = inputs_hash({"episodes": 10, "terrain": "flat"}, "a1")
    assert a == inputs_hash({"terrain": "flat", "episodes": 10}, "a1")  # key order is irrelevant
    assert a != inputs_hash({"episodes": 11, "terrain": "flat"}, "a1")
    assert a != inputs_hash("a1", {"episodes": 10, "terrain": "flat"})  # part order is not
    assert inputs_hash(["ab", "c"]) != inputs_hash(["a", "bc"])
    assert len(a) == 16


def test_inputs_hash_of_files_uses_content(tmp_path):
    policy = tmp_path / "policy.pt"
    policy.write_bytes(b"weights v1")
    copy = tmp_path / "elsewhere.pt"
    copy.write_bytes(b"weights v1")
    first = inputs_hash({"episodes": 10}, policy)
    assert inputs_hash({"episodes": 10}, copy) == first  # the name does not matter
    assert inputs_hash({"episodes": 10}, str(policy)) != first  # a str is a value, not a file

    policy.write_bytes(b"weights v2")
    assert inputs_hash({"episodes": 10}, policy) != first
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        inputs_hash(tmp_path / "missing.pt")


def test_inputs_hash_of_a_folder(tmp_path):
    folder = tmp_path / "ckpt"
    folder.mkdir()
    (folder / "iter_000001.pt").write_bytes(b"one")
    first = inputs_hash(folder)
    (folder / "iter_000002.pt").write_bytes(b"two")
    assert inputs_hash(folder) != first


# --- run_checkpointed ----------------------------------------------------------------


def test_first_run_writes_outputs_and_marker(tmp_path):
    stage = FakeStage()
    messages = []
    result = run_checkpointed(tmp_path, "evaluate", "h1", "cfg1", stage, log=messages.append)

    assert stage.calls == 1 and not result.skipped
    marker = json.loads((tmp_path / "evaluate" / MARKER_NAME).read_text())
    assert marker == result.marker
    assert marker["stage"] == "evaluate"
    assert marker["inputs_hash"] == "h1" and marker["config_hash"] == "cfg1"
    assert marker["outputs"] == ["evaluate/report.json"]
    assert marker["finished_at"].endswith("+00:00")
    assert stage_status(tmp_path, "evaluate", "h1") == "complete"
    assert messages == ["evaluate: running (not done yet)"]


def test_same_inputs_skip(tmp_path):
    stage = FakeStage()
    run_checkpointed(tmp_path, "mirror", "h1", "cfg", stage, log=lambda _: None)
    messages = []
    result = run_checkpointed(tmp_path, "mirror", "h1", "cfg", stage, log=messages.append)
    assert result.skipped and stage.calls == 1
    assert result.marker["outputs"] == ["mirror/report.json"]
    assert len(messages) == 1 and "skipping" in messages[0] and "--force" in messages[0]


def test_changed_inputs_rerun(tmp_path):
    run_checkpointed(tmp_path, "mirror", "h1", "cfg", FakeStage("old"), log=lambda _: None)
    assert stage_status(tmp_path, "mirror", "h2") == "stale"
    messages = []
    result = run_checkpointed(tmp_path, "mirror", "h2", "cfg", FakeStage("new"), log=messages.append)
    assert not result.skipped
    assert messages == ["mirror: running (inputs changed or earlier result damaged)"]
    assert result.marker["inputs_hash"] == "h2"
    assert json.loads((tmp_path / "mirror" / "report.json").read_text()) == {"content": "new"}
    assert stage_status(tmp_path, "mirror", "h2") == "complete"


def test_force_reruns_a_complete_stage(tmp_path):
    stage = FakeStage()
    run_checkpointed(tmp_path, "export", "h1", "cfg", stage, log=lambda _: None)
    messages = []
    result = run_checkpointed(tmp_path, "export", "h1", "cfg", stage, force=True, log=messages.append)
    assert not result.skipped and stage.calls == 2
    assert messages == ["export: running (forced)"]


def test_failing_stage_leaves_no_marker(tmp_path):
    with pytest.raises(RuntimeError, match="diverged"):
        run_checkpointed(tmp_path, "impact-test", "h1", "cfg", failing_stage, log=lambda _: None)
    assert not (tmp_path / "impact-test" / MARKER_NAME).exists()
    assert stage_status(tmp_path, "impact-test", "h1") == "missing"


def test_failed_rerun_removes_the_old_marker(tmp_path):
    run_checkpointed(tmp_path, "curriculum", "h1", "cfg", FakeStage(), log=lambda _: None)
    with pytest.raises(RuntimeError):
        run_checkpointed(tmp_path, "curriculum", "h2", "cfg", failing_stage, log=lambda _: None)
    # The folder may be half rewritten: the old marker must not vouch for it any more.
    assert stage_status(tmp_path, "curriculum", "h1") == "missing"


def test_stage_whose_outputs_vanished_is_stale(tmp_path):
    run_checkpointed(tmp_path, "evaluate", "h1", "cfg", FakeStage(), log=lambda _: None)
    (tmp_path / "evaluate" / "report.json").unlink()
    assert stage_status(tmp_path, "evaluate", "h1") == "stale"
    expected = re.escape("outputs of its evaluate stage are missing (evaluate/report.json)")
    with pytest.raises(StageError, match=expected):
        require_complete(tmp_path, "evaluate")


def test_damaged_marker_is_stale(tmp_path):
    run_checkpointed(tmp_path, "train", "h1", "cfg", FakeStage(), log=lambda _: None)
    marker = tmp_path / "train" / MARKER_NAME
    marker.write_text('{"stage": "tra')
    assert stage_status(tmp_path, "train", "h1") == "stale"
    with pytest.raises(StageError, match=re.escape(f"{marker}: stage marker is damaged")):
        require_complete(tmp_path, "train")


def test_clear_stage_removes_only_the_marker(tmp_path):
    run_checkpointed(tmp_path, "train", "h1", "cfg", FakeStage(), log=lambda _: None)
    clear_stage(tmp_path, "train")
    assert stage_status(tmp_path, "train", "h1") == "missing"
    assert (tmp_path / "train" / "report.json").exists()
    clear_stage(tmp_path, "train")  # clearing twice is fine


# --- mark_complete and require_complete ---------------------------------------


def test_mark_complete_checks_outputs(tmp_path, monkeypatch):
    run_dir = tmp_path / "run"
    (run_dir / "export").mkdir(parents=True)
    (run_dir / "export" / "policy.onnx").write_bytes(b"onnx")
    marker = mark_complete(run_dir, "export", "h", "c", [run_dir / "export" / "policy.onnx"])
    assert marker["outputs"] == ["export/policy.onnx"]
    # Relative paths are ordinary paths (from the working directory), as with any Path.
    monkeypatch.chdir(tmp_path)
    marker = mark_complete(Path("run"), "export", "h", "c", ["run/export/policy.onnx"])
    assert marker["outputs"] == ["export/policy.onnx"]

    with pytest.raises(StageError, match="does not exist"):
        mark_complete(run_dir, "export", "h", "c", [run_dir / "export" / "never-written.onnx"])
    outside = tmp_path / "outside.txt"
    outside.write_text("x")
    with pytest.raises(StageError, match="outside the run directory"):
        mark_complete(run_dir, "export", "h", "c", [outside])


def test_require_complete_explains_what_to_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run_dir = Path("runs/X")
    message = (
        "run X has not finished its train stage (no runs/X/train/COMPLETE.json): "
        "run `agile train` first"
    )
    with pytest.raises(StageError, match=re.escape(message)):
        require_complete(run_dir, "train")

    run_checkpointed(run_dir, "train", "h1", "cfg", FakeStage(), log=lambda _: None)
    assert require_complete(run_dir, "train")["inputs_hash"] == "h1"


def test_unknown_stage_is_rejected(tmp_path):
    with pytest.raises(ValueError, match="unknown stage 'evaluation'"):
        stage_status(tmp_path, "evaluation", "h")
