"""Tests for agile_cli.rl.checkpoint: atomic saves, damage detection, latest, pruning, RNG."""

import os
import random
import re

import numpy as np
import pytest
import torch

from agile_cli.rl.checkpoint import (
    LATEST_POINTER,
    CheckpointError,
    checkpoint_path,
    find_resume_checkpoint,
    latest_checkpoint,
    load_checkpoint,
    prune_checkpoints,
    restore_rng_state,
    rng_state_dict,
    save_checkpoint,
)


def payload(iteration: int) -> dict:
    return {
        "iteration": iteration,
        "policy": {"weight": torch.full((4, 3), float(iteration)), "bias": torch.zeros(4)},
        "optimizer": {"lr": 3e-4, "betas": [0.9, 0.999]},
        "note": None,
    }


def save_iterations(ckpt_dir, iterations) -> None:
    for iteration in iterations:
        save_checkpoint(checkpoint_path(ckpt_dir, iteration), payload(iteration))


def cut_in_half(path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def test_save_and_load_round_trip(tmp_path):
    path = checkpoint_path(tmp_path / "ckpt", 12)
    assert path.name == "iter_000012.pt"
    save_checkpoint(path, payload(12))
    loaded = load_checkpoint(path)
    assert loaded["iteration"] == 12
    assert torch.equal(loaded["policy"]["weight"], torch.full((4, 3), 12.0))
    assert loaded["optimizer"] == {"lr": 3e-4, "betas": [0.9, 0.999]}
    assert (path.parent / LATEST_POINTER).read_text() == "iter_000012.pt\n"


@pytest.mark.parametrize("failing", ["os.replace", "torch.save"])
def test_failed_save_leaves_previous_checkpoint_intact(tmp_path, monkeypatch, failing):
    ckpt_dir = tmp_path / "ckpt"
    save_iterations(ckpt_dir, [1])
    before = (ckpt_dir / "iter_000001.pt").read_bytes()

    def boom(*args, **kwargs):
        raise OSError("disk full")

    module, name = failing.split(".")
    monkeypatch.setattr({"os": os, "torch": torch}[module], name, boom)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(checkpoint_path(ckpt_dir, 1), payload(99))  # overwrite attempt
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(checkpoint_path(ckpt_dir, 2), payload(2))
    monkeypatch.undo()

    assert (ckpt_dir / "iter_000001.pt").read_bytes() == before
    assert load_checkpoint(ckpt_dir / "iter_000001.pt")["iteration"] == 1
    assert sorted(p.name for p in ckpt_dir.iterdir()) == ["iter_000001.pt", LATEST_POINTER]
    assert (ckpt_dir / LATEST_POINTER).read_text() == "iter_000001.pt\n"


def test_payload_that_needs_full_unpickling_is_refused_at_save(tmp_path):
    path = tmp_path / "iter_000001.pt"
    expected = re.escape(f"{path}: payload would not load with weights_only=True")
    with pytest.raises(CheckpointError, match=expected):
        save_checkpoint(path, {"obs_mean": np.zeros(3)})
    assert list(tmp_path.iterdir()) == []


def test_missing_checkpoint(tmp_path):
    path = tmp_path / "iter_000001.pt"
    with pytest.raises(CheckpointError, match=re.escape(f"{path}: checkpoint not found")):
        load_checkpoint(path)


def test_truncated_checkpoint_names_the_file(tmp_path):
    path = checkpoint_path(tmp_path, 1)
    save_checkpoint(path, payload(1))
    cut_in_half(path)
    with pytest.raises(CheckpointError, match=re.escape(f"{path}: checkpoint is truncated")):
        load_checkpoint(path)


def test_overwritten_bytes_are_detected(tmp_path):
    path = checkpoint_path(tmp_path, 1)
    save_checkpoint(path, {"weight": torch.randn(10_000)})
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 64] = bytes(64)  # inside the tensor data: torch alone would not notice
    path.write_bytes(bytes(data))
    expected = re.escape(f"{path}: checkpoint is corrupt (checksum mismatch")
    with pytest.raises(CheckpointError, match=expected):
        load_checkpoint(path)


def test_garbage_file_is_refused(tmp_path):
    path = tmp_path / "iter_000001.pt"
    path.write_bytes(b"not a checkpoint" * 10)
    with pytest.raises(CheckpointError, match=re.escape(str(path))):
        load_checkpoint(path)


def test_latest_follows_the_pointer(tmp_path):
    save_iterations(tmp_path, [1, 2, 3])
    # The pointer is the commit point, even where a newer file exists.
    (tmp_path / LATEST_POINTER).write_text("iter_000002.pt\n")
    assert latest_checkpoint(tmp_path) == tmp_path / "iter_000002.pt"


def test_latest_falls_back_when_pointer_names_a_corrupt_file(tmp_path):
    save_iterations(tmp_path, [1, 2, 10])
    cut_in_half(tmp_path / "iter_000010.pt")
    point = find_resume_checkpoint(tmp_path)
    assert point.path == tmp_path / "iter_000002.pt"
    assert [p.name for p, _ in point.damaged] == ["iter_000010.pt"] and "truncated" in point.damaged[0][1]
    assert latest_checkpoint(tmp_path) == tmp_path / "iter_000002.pt"


@pytest.mark.parametrize("pointer", [None, b"", b"../elsewhere.pt\n", b"\xff\xfe"])
def test_latest_falls_back_when_pointer_is_missing_or_damaged(tmp_path, pointer):
    # iter_1000000.pt sorts before iter_999999.pt as text: the order must be numeric.
    save_iterations(tmp_path, [999_998, 999_999, 1_000_000])
    (tmp_path / LATEST_POINTER).unlink()
    if pointer is not None:
        (tmp_path / LATEST_POINTER).write_bytes(pointer)
    point = find_resume_checkpoint(tmp_path)
    assert point.path == tmp_path / "iter_1000000.pt" and point.damaged == []


def test_no_intact_checkpoint_is_an_error_naming_the_damaged_files(tmp_path):
    save_iterations(tmp_path, [1, 2])
    cut_in_half(tmp_path / "iter_000001.pt")
    cut_in_half(tmp_path / "iter_000002.pt")
    with pytest.raises(CheckpointError, match="no intact checkpoint.*iter_000002.pt.*iter_000001.pt"):
        find_resume_checkpoint(tmp_path)


def test_latest_without_any_loadable_checkpoint(tmp_path):
    assert latest_checkpoint(tmp_path / "never-created") is None
    assert latest_checkpoint(tmp_path) is None
    save_iterations(tmp_path, [1])
    cut_in_half(tmp_path / "iter_000001.pt")
    with pytest.raises(CheckpointError, match="no intact checkpoint"):  # damaged is not "never had one"
        latest_checkpoint(tmp_path)


def test_prune_keeps_newest_and_latest(tmp_path):
    save_iterations(tmp_path, [1, 2, 3, 4, 5])
    (tmp_path / LATEST_POINTER).write_text("iter_000002.pt\n")
    deleted = prune_checkpoints(tmp_path, keep_last=2)
    assert sorted(p.name for p in deleted) == ["iter_000001.pt", "iter_000003.pt"]
    remaining = sorted(p.name for p in tmp_path.glob("*.pt"))
    assert remaining == ["iter_000002.pt", "iter_000004.pt", "iter_000005.pt"]

    deleted = prune_checkpoints(tmp_path, keep_last=0)
    assert [p.name for p in deleted] == ["iter_000004.pt", "iter_000005.pt"]
    assert [p.name for p in tmp_path.glob("*.pt")] == ["iter_000002.pt"]
    with pytest.raises(ValueError):
        prune_checkpoints(tmp_path, keep_last=-1)


def test_pruning_after_every_save_keeps_the_newest_files(tmp_path):
    """As the trainer prunes: after each save. The old slice kept one file while fewer
    than keep_last existed (files[-1:]), so there was never an older one to fall back to."""
    for i in range(1, 6):
        save_checkpoint(checkpoint_path(tmp_path, i), {"weight": torch.tensor([float(i)])})
        prune_checkpoints(tmp_path, keep_last=3)
        expected = [f"iter_{k:06d}.pt" for k in range(max(1, i - 2), i + 1)]
        assert sorted(p.name for p in tmp_path.glob("iter_*.pt")) == expected


def draw() -> tuple:
    return (
        torch.rand(5),
        torch.randn(3),
        np.random.rand(5),
        np.random.standard_normal(3),
        [random.random() for _ in range(3)],
        random.gauss(0.0, 1.0),
    )


def test_rng_state_round_trips_through_a_weights_only_file(tmp_path):
    torch.manual_seed(0)
    np.random.seed(0)
    random.seed(0)
    # Odd numbers of Gaussian draws leave a cached second value in numpy's and
    # python's generators: that cache is part of the state too.
    np.random.standard_normal(1)
    random.gauss(0.0, 1.0)

    path = tmp_path / "iter_000001.pt"
    save_checkpoint(path, {"rng": rng_state_dict()})
    expected = draw()
    draw()  # move every generator on, as further training would

    restore_rng_state(load_checkpoint(path)["rng"])
    again = draw()
    for want, got in zip(expected, again):
        if isinstance(want, torch.Tensor):
            assert torch.equal(want, got)
        else:
            np.testing.assert_array_equal(want, got)
