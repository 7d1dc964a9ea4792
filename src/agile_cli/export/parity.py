"""The parity check of an export (`verify_export`): it drives the trained policy in the simulator
with lateral pushes to the left and right (so that the selector really switches), replays the
recorded observations step by step through the PyTorch controller and the exported model
(`load_exported`), each carrying its own selector state, and compares actions and states. It
also times the exported model at batch 1 on the CPU (the target is below 1 ms per call).
"""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agile_cli.control.batched import PolicyController
from agile_cli.env.batched import A1Batch
from agile_cli.env.config import EnvConfig
from agile_cli.export.controller import (
    FORMATS, INPUT_NAMES, METADATA_FILE, OUTPUT_NAMES, STATE_DTYPE, ExportError, deployed_module, file_sha256,
    import_extra, quiet_exporter,
)
from agile_cli.rl.actor_critic import ActorMean
from agile_cli.run.controller import load_controller
from agile_cli.run.stages import stage_dir
from agile_cli.symmetry.impact_test import set_lateral_velocity
from agile_cli.tracking.manifest import host_info, utc_now_iso


PARITY_TOLERANCE = 1e-5  # max |action difference| allowed between PyTorch and the export
LATENCY_TARGET_MS = 1.0  # per call at batch 1: far below the 20 ms of a 50 Hz control step

# The recorded sequence of the parity check: robots walk with their training commands
# and are pushed sideways, even robots first to the left, odd ones first to the right,
# every robot alternating sides from push to push.
PARITY_ENVS = 4
PARITY_DURATION_S = 4.0
PUSH_INTERVAL_S = 1.0
PUSH_SPEED = 1.0  # m/s lateral trunk velocity: tilts the trunk far beyond the band
LATENCY_CALLS = 1000
LATENCY_WARMUP_CALLS = 100  # caches and allocators settle during the first calls


# ----------------------------------------------------------------------------- loading
class ExportedController:
    """An exported model behind one numpy call, as deployment code in Python would run it.

    `controller(obs, mirror_active)` with obs (B, 48 or 51) float32 and mirror_active (B,)
    float32 returns (action (B, 12), mirror_active_next (B,)) as numpy arrays.
    """

    def __init__(self, model_path: Path, fmt: str):
        self.format = fmt
        if fmt == "onnx":
            ort = import_extra("onnxruntime")

            options = ort.SessionOptions()
            # One thread: a robot's control computer shares its cores with everything else.
            options.intra_op_num_threads = 1
            options.inter_op_num_threads = 1
            self._session = ort.InferenceSession(str(model_path), options, providers=["CPUExecutionProvider"])
        elif fmt == "pt2":
            with quiet_exporter():
                self._module = torch.export.load(str(model_path)).module()
        else:
            raise ExportError(f"unknown export format {fmt!r}; formats: {', '.join(FORMATS)}")

    def __call__(self, obs: np.ndarray, mirror_active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.format == "onnx":
            action, state = self._session.run(list(OUTPUT_NAMES), dict(zip(INPUT_NAMES, (obs, mirror_active))))
            return action, state
        with torch.no_grad():
            action, state = self._module(torch.from_numpy(obs), torch.from_numpy(mirror_active))
        return action.numpy(), state.numpy()


def load_exported(export_dir: Path) -> tuple[ExportedController, dict[str, Any]]:
    """The model in `export_dir` (format from its `controller.json`) and that metadata."""
    export_dir = Path(export_dir)
    metadata_path = export_dir / METADATA_FILE
    if not metadata_path.exists():
        raise ExportError(f"{metadata_path} does not exist: export the controller first (`agile export-controller`)")
    meta = json.loads(metadata_path.read_text(encoding="utf-8"))
    model_path = export_dir / meta["model_file"]
    if not model_path.exists() or file_sha256(model_path) != meta["model_sha256"]:
        raise ExportError(f"{model_path} is missing or is not the model {metadata_path} describes; export again")
    return ExportedController(model_path, meta["format"]), meta


# ----------------------------------------------------------------------------- verification
def record_observations(actor: ActorMean, env_cfg: EnvConfig, *, num_envs: int = PARITY_ENVS,
                        duration_s: float = PARITY_DURATION_S, push_interval_s: float = PUSH_INTERVAL_S,
                        push_speed: float = PUSH_SPEED, seed: int = 0) -> np.ndarray:
    """Observations (steps, num_envs, the layout's size) float32 of the trained policy under lateral pushes.

    Nominal model, flat ground, no noise. Pushes come half an interval into each
    interval; a robot that falls keeps lying there (no reset), which is just more data.
    """
    cfg = env_cfg.nominal(num_envs, duration_s=duration_s)
    policy = PolicyController(actor)
    steps = int(round(duration_s / cfg.control_dt))
    interval = max(1, int(round(push_interval_s / cfg.control_dt)))
    first_side = np.where(np.arange(num_envs) % 2 == 0, 1.0, -1.0)  # +1 = push to the left
    everyone = np.ones(num_envs, dtype=bool)
    frames = np.empty((steps, num_envs, cfg.obs_layout.size), dtype=np.float32)
    sim = A1Batch(cfg, seed)
    try:
        for t in range(steps):
            if t % interval == interval // 2:
                set_lateral_velocity(sim, push_speed * first_side * (-1.0) ** (t // interval), everyone)
            frames[t] = sim.obs
            sim.step(policy.act(sim.obs))
    finally:
        sim.close()
    return frames


@contextmanager
def _torch_threads(count: int) -> Iterator[None]:
    """Run torch with `count` intra-op threads, then restore the previous count (the
    onnxruntime session has its own setting, 1 thread, from `ExportedController`)."""
    before = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def measure_latency(call: Callable[[np.ndarray, np.ndarray], Any], obs: np.ndarray,
                    calls: int = LATENCY_CALLS) -> dict[str, float]:
    """Median and 99th percentile (ms) of `call(obs_row, state)` at batch 1, one torch thread."""
    rows = obs.reshape(-1, obs.shape[-1])
    inputs = [np.ascontiguousarray(rows[i % len(rows)][None]) for i in range(calls)]
    state = np.zeros(1, dtype=STATE_DTYPE)
    times_ms = []
    with _torch_threads(1):
        for i in range(LATENCY_WARMUP_CALLS):
            call(inputs[i % calls], state)
        for x in inputs:
            start = time.perf_counter_ns()
            call(x, state)
            times_ms.append((time.perf_counter_ns() - start) / 1e6)
    return {"median_ms": statistics.median(times_ms),
            "p99_ms": statistics.quantiles(times_ms, n=100, method="inclusive")[98], "calls": calls}


def verify_export(run_dir: Path, export_dir: Path | None = None, *, num_envs: int = PARITY_ENVS,
                  duration_s: float = PARITY_DURATION_S, latency_calls: int = LATENCY_CALLS,
                  seed: int = 0) -> dict[str, Any]:
    """Parity of the exported model with the run's PyTorch controller, and its latency.

    Records a pushed sequence (`record_observations`), then steps the PyTorch controller
    and the exported model through it side by side, each carrying its own selector
    state. Passes when every action agrees within PARITY_TOLERANCE, the states never
    disagree and, for a composite controller, the selector switched at least once (else
    the sequence would not have tested the mirror branch).
    """
    run_dir = Path(run_dir)
    export_dir = stage_dir(run_dir, "export") if export_dir is None else Path(export_dir)
    controller = load_controller(run_dir)
    module = deployed_module(controller)
    exported, meta = load_exported(export_dir)
    frames = record_observations(controller.actor, controller.cfg.env, num_envs=num_envs, duration_s=duration_s,
                                 seed=seed)

    ref_state = torch.zeros(num_envs, dtype=torch.bool)
    exp_state = np.zeros(num_envs, dtype=STATE_DTYPE)
    max_diff, mismatches, switches = 0.0, 0, 0
    for frame in frames:
        ref_action, ref_next = controller.act_with_state(torch.from_numpy(frame), ref_state)
        action, exp_state = exported(frame, exp_state)
        max_diff = max(max_diff, float(np.abs(action - ref_action.numpy()).max()))
        mismatches += int(((exp_state != 0) != ref_next.numpy()).sum())
        switches += int((ref_next != ref_state).sum())
        ref_state = ref_next

    def eager(obs: np.ndarray, state: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():
            return module(torch.from_numpy(obs), torch.from_numpy(state))

    latency = {"exported": measure_latency(exported, frames, latency_calls),
               "pytorch_eager": measure_latency(eager, frames, latency_calls)}
    passed = max_diff <= PARITY_TOLERANCE and mismatches == 0 and (controller.kind == "policy" or switches > 0)
    return {
        "format": meta["format"], "controller": controller.kind, "model": str(export_dir / meta["model_file"]),
        "model_sha256": meta["model_sha256"], "steps": len(frames), "robots": num_envs,
        "max_abs_diff": max_diff, "tolerance": PARITY_TOLERANCE, "state_mismatches": mismatches,
        "switches": switches, "passed": passed, "latency": latency, "latency_target_ms": LATENCY_TARGET_MS,
        "latency_ok": latency["exported"]["median_ms"] < LATENCY_TARGET_MS,
        "host": host_info(), "torch_threads": 1, "checked_at": utc_now_iso(),
    }
