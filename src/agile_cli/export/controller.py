"""Export the deployable controller of a run as one model file, and check the export.

What a robot runs (paper Fig. 5E) is more than the policy network: observation
normalization, the trained MLP, the mirror-world network and the roll-angle selector
with its hysteresis state. `export_controller` writes all of it as ONE model

    (obs [B, 48] float32 (51 with the filtered tracking error), mirror_active [B] float32) -> (action [B, 12], mirror_active_next [B] float32)

in ONNX (`RUN/export/controller.onnx`) or as a torch.export program (`RUN/export/controller.pt2`).
The selector state is an explicit input and output: the model itself is stateless and
deployment code carries `mirror_active` from one call to the next (0 at start and after
a reset, 1 while the mirror-world network acts). The state is float rather than bool
because not every inference runtime accepts bool tensors; the model reads any nonzero
value as "mirror-world network active". A run without a mirror stage exports its plain
policy behind the same interface (mirror_active_next is always 0), so deployment code
does not change when a composite controller replaces it.

Next to the model, `controller.json` says everything a deployment needs and nothing in
the model file says: the observation layout, the joint order, theta0, the drive gains
and action scale, torque limit, control rate, the selector's advantage side, band and
roll convention, the tensor names, and the run it came from (manifest and config hash).

The export is the run's `export` stage (marker `RUN/export/COMPLETE.json`): rerunning it
with the same inputs (format, policy, composite controller, manifest, code) is skipped.

`export.parity.verify_export` is the parity check of an export.

Exporter paths with torch 2.13: both go through `torch.export` (the TorchScript-based
ONNX exporter and `torch.jit.script` are deprecated): ONNX with `torch.onnx.export(...,
dynamo=True)` (onnxscript translates the exported graph), and `pt2` as the
`torch.export.ExportedProgram` itself (`torch.export.save`; load it with
`torch.export.load(path).module()`), a batch dimension dynamic in both. The selector's
logic is tensor arithmetic (`torch.where`), so the exported graph keeps it as written.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from importlib import metadata
from pathlib import Path
from types import ModuleType
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from agile_cli.choices import EXPORT_FORMATS
from agile_cli.control.composite import CompositeController, deterministic_policy
from agile_cli.env.config import EnvConfig
from agile_cli.env.observation import ACTION_SIZE
from agile_cli.errors import AgileError
from agile_cli.interrupts import import_held
from agile_cli.robot import a1
from agile_cli.robot.layout import JOINT_NAMES
from agile_cli.run.controller import RunController, load_controller
from agile_cli.run.layout import RunError, require_run_dir
from agile_cli.run.stages import inputs_hash, marker_path, run_checkpointed, stage_dir
from agile_cli.tracking.manifest import (
    RunManifest, atomic_write_bytes, code_version, config_hash, utc_now_iso, write_json_atomic,
)

Format = Literal[EXPORT_FORMATS]

FORMATS: tuple[str, ...] = EXPORT_FORMATS
MODEL_FILES: dict[str, str] = {"onnx": "controller.onnx", "pt2": "controller.pt2"}
METADATA_FILE = "controller.json"
PARITY_FILE = "parity.json"
MANIFEST_FILE = "manifest.json"
ONNX_OPSET = 18  # the torch.export-based exporter's own opset (no version conversion); onnxruntime >= 1.14 runs it

INPUT_NAMES = ("obs", "mirror_active")
OUTPUT_NAMES = ("action", "mirror_active_next")
STATE_DTYPE = np.float32  # of mirror_active in and out (see the module docstring)


ROLL_CONVENTION = (
    "roll = atan2(-g_y, -g_z) of the observation's body-frame gravity block; "
    "roll > 0: right side down, roll < 0: left side down"
)
SELECTOR_RULE = (
    "lean = -roll * s with s = +1 for a left, -1 for a right advantage; "
    "mirror_active_next = lean < -band or (mirror_active and not lean > band)"
)
DRIVE_LAW = "tau = kp * (theta0 + action_scale * action - theta) - kd * theta_dot, |tau| <= torque_limit"
# how the robot side keeps the block "tracking_error_lowpass" (env/batched.py computes it so)
TRACKING_ERROR_LOWPASS_RULE = (
    "e = command - (base_lin_vel[0], base_lin_vel[1], base_ang_vel[2]) of this call's observation; "
    "m = m + gain * (e - m) once per control step, then each component of m clipped to [-clip, clip] "
    "where clip is not null; m = 0 at start and after a reset; "
    "the block holds m after this step's update; gain = 1 - exp(-control_dt / time_constant_s)"
)


def tracking_error_lowpass_metadata(env: EnvConfig) -> dict[str, Any]:
    """The filter behind the observation's "tracking_error_lowpass" block, where it has one."""
    if env.tracking_error_lowpass_gain == 0:
        return {}
    return {"tracking_error_lowpass": {"time_constant_s": env.observation.tracking_error_lowpass_s,
                                       "control_dt": env.control_dt, "gain": env.tracking_error_lowpass_gain,
                                       "clip": env.observation.tracking_error_lowpass_clip,
                                       "rule": TRACKING_ERROR_LOWPASS_RULE}}


class ExportError(AgileError):
    """The controller cannot be exported or checked; the message says why."""


def import_extra(module: str) -> ModuleType:
    """A module of the optional `export` extra (onnx, onnxscript, onnxruntime), or one error
    line saying how to install it; Ctrl-C during the import is an interrupt, not an
    ImportError (`interrupts_held`)."""
    try:
        return import_held(module)
    except ImportError:
        raise ExportError(f"{module} is not installed (it comes with the `export` extra): "
                          "pip install 'agile-cli[export]'") from None


# ----------------------------------------------------------------------------- the exported module
class DeployedComposite(nn.Module):
    """The composite controller with its selector state as explicit input and output."""

    def __init__(self, composite: CompositeController):
        super().__init__()
        self.composite = composite

    def forward(self, obs: torch.Tensor, mirror_active: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        action, active = self.composite.act_with_state(obs, mirror_active != 0)
        return action, active.to(obs.dtype)


class DeployedPolicy(nn.Module):
    """The plain policy behind the composite's interface: the mirror network never acts."""

    def __init__(self, policy: nn.Module):
        super().__init__()
        self.policy = policy

    def forward(self, obs: torch.Tensor, mirror_active: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.policy(obs), torch.zeros_like(mirror_active, dtype=obs.dtype)


@contextmanager
def _as_export_error() -> Iterator[None]:
    """A run that cannot be exported says so as an ExportError (the run layer's RunError reworded)."""
    try:
        yield
    except RunError as e:
        raise ExportError(str(e)) from None


def deployed_module(controller: RunController) -> nn.Module:
    """The module that is exported: the composite, or the plain policy behind its interface."""
    if controller.composite is None:
        return DeployedPolicy(deterministic_policy(controller.actor)).eval()
    return DeployedComposite(controller.composite).eval()


# ----------------------------------------------------------------------------- writing
def export_controller(run_dir: Path, fmt: str = "onnx", out_dir: Path | None = None, *, force: bool = False,
                      log: Callable[[str], None] = print, allow_incomplete: bool = False) -> dict[str, Any]:
    """Export the run's controller as `fmt` ("onnx" or "pt2") with its metadata.

    Without `out_dir` this is the run's export stage (`RUN/export/`, with a stage marker;
    skipped when already complete for the same inputs unless `force`). With `out_dir` the
    files go there, always rewritten and without a marker (the marker records the run's
    own folder only). Returns what was written.
    """
    if fmt not in FORMATS:
        raise ExportError(f"unknown export format {fmt!r}; formats: {', '.join(FORMATS)}")
    run_dir = Path(run_dir)
    with _as_export_error():
        require_run_dir(run_dir, manifest=True)  # the metadata names the run's manifest
    train_complete = marker_path(run_dir, "train").exists()
    if not train_complete and not allow_incomplete:
        raise ExportError(f"run {run_dir.name} has not finished its train stage (no {marker_path(run_dir, 'train')}): "
                          f"finish it with `agile train --resume {run_dir}`, or export its latest checkpoint "
                          "with --allow-incomplete (recorded in controller.json)")
    with _as_export_error():  # e.g. a composite built from another policy: not exported
        controller = load_controller(run_dir)  # the composite once the mirror stage is complete

    def build(out: Path) -> list[Path]:
        return write_export(controller, run_dir, fmt, out, train_complete=train_complete)

    skipped = False
    if out_dir is None:
        out = stage_dir(run_dir, "export")
        sources = [controller.policy_source, run_dir / MANIFEST_FILE]
        if controller.composite_source is not None:
            sources.append(controller.composite_source)
        settings = {"format": fmt, "opset": ONNX_OPSET if fmt == "onnx" else None, "train_complete": train_complete}
        h = inputs_hash(settings, *sources, code_version())
        skipped = run_checkpointed(run_dir, "export", h, config_hash(settings), build, force=force, log=log).skipped
    else:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        build(out)
    return {"skipped": skipped, "format": fmt, "controller": controller.kind, "train_complete": train_complete,
            "policy": str(controller.policy_source), "dir": str(out),
            "model": str(out / MODEL_FILES[fmt]), "metadata": str(out / METADATA_FILE)}


def write_export(controller: RunController, run_dir: Path, fmt: str, out: Path, *, train_complete: bool = True) -> list[Path]:
    """Write the model and its metadata into `out`; returns the two paths."""
    # One model per folder: a model of the other format, or a parity report of an
    # earlier model, next to this metadata would describe something that is not there.
    for stale in [out / name for other, name in MODEL_FILES.items() if other != fmt] + [out / PARITY_FILE]:
        stale.unlink(missing_ok=True)
    model_path = out / MODEL_FILES[fmt]
    module = deployed_module(controller)
    obs_size = controller.cfg.env.obs_layout.size
    data = onnx_bytes(module, obs_size) if fmt == "onnx" else pt2_bytes(module, obs_size)
    atomic_write_bytes(model_path, data)
    metadata_path = out / METADATA_FILE
    write_json_atomic(metadata_path, {**controller_metadata(controller, run_dir, fmt, model_path),
                                      "train_complete": train_complete})
    return [model_path, metadata_path]


def _example_inputs(obs_size: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Inputs the exporters run the module on: batch 2, so no size is mistaken for a constant."""
    return torch.zeros(2, obs_size), torch.tensor([0.0, 1.0])


def _exported_program(module: nn.Module, obs_size: int) -> torch.export.ExportedProgram:
    """`torch.export` of the controller with a dynamic batch dimension shared by both inputs."""
    batch = torch.export.Dim("batch", min=1, max=65536)
    with torch.no_grad():
        return torch.export.export(module, _example_inputs(obs_size), dynamic_shapes=({0: batch}, {0: batch}))


@contextmanager
def quiet_exporter() -> Iterator[None]:
    """Silence torch's own notices during export (internal deprecations, axis-name remarks)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*LeafSpec.*", category=FutureWarning)
        warnings.filterwarnings("ignore", message=r".*axis name.*", category=UserWarning)
        yield


def onnx_bytes(module: nn.Module, obs_size: int) -> bytes:
    """The module as an ONNX model with a dynamic batch dimension (checked by onnx)."""
    onnx = import_extra("onnx")
    import_extra("onnxscript")  # torch's ONNX exporter imports it; said here as one line if missing

    with quiet_exporter(), contextlib.redirect_stdout(io.StringIO()):  # the exporter narrates its passes
        program = torch.onnx.export(_exported_program(module, obs_size), input_names=list(INPUT_NAMES),
                                    output_names=list(OUTPUT_NAMES), opset_version=ONNX_OPSET, dynamo=True,
                                    verbose=False)
    buffer = io.BytesIO()
    program.save(buffer)
    data = buffer.getvalue()
    onnx.checker.check_model(onnx.load_model_from_string(data))
    return data


def pt2_bytes(module: nn.Module, obs_size: int) -> bytes:
    """The module as a `torch.export` program file (`torch.export.save`)."""
    buffer = io.BytesIO()
    with quiet_exporter():
        torch.export.save(_exported_program(module, obs_size), buffer)
    return buffer.getvalue()


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _relative(path: Path, run_dir: Path) -> str:
    """`path` relative to the run directory where it lies inside it (portable metadata)."""
    try:
        return Path(path).resolve().relative_to(Path(run_dir).resolve()).as_posix()
    except ValueError:
        return str(path)


def controller_metadata(controller: RunController, run_dir: Path, fmt: str, model_path: Path) -> dict[str, Any]:
    """Contents of `controller.json`: the interface and the robot-side constants of the model."""
    manifest_path = Path(run_dir) / MANIFEST_FILE
    manifest = RunManifest.load(manifest_path)
    control = controller.cfg.env.control
    layout = controller.cfg.env.obs_layout
    batch = "batch"
    return {
        "format": fmt,
        "model_file": model_path.name,
        "model_sha256": file_sha256(model_path),
        "opset": ONNX_OPSET if fmt == "onnx" else None,
        "controller": controller.kind,
        "inputs": [
            {"name": INPUT_NAMES[0], "dtype": "float32", "shape": [batch, layout.size],
             "description": "raw observation in `observation.blocks` order; the model normalizes it"},
            {"name": INPUT_NAMES[1], "dtype": "float32", "shape": [batch],
             "description": "selector state returned by the previous call; 0 at start and after a reset"},
        ],
        "outputs": [
            {"name": OUTPUT_NAMES[0], "dtype": "float32", "shape": [batch, ACTION_SIZE],
             "description": "joint target offsets: theta_target = theta0 + action_scale * action"},
            {"name": OUTPUT_NAMES[1], "dtype": "float32", "shape": [batch],
             "description": "1 where the mirror-world network acts; pass it as mirror_active next call"},
        ],
        "observation": {"size": layout.size, "blocks": layout.as_dict(),
                        **tracking_error_lowpass_metadata(controller.cfg.env)},
        "joint_order": list(JOINT_NAMES),
        "theta0": a1.standing_joint_positions().tolist(),
        "drive": {"law": DRIVE_LAW, "kp": control.kp, "kd": control.kd, "action_scale": control.action_scale,
                  "action_clip": control.action_clip, "torque_limit": a1.TORQUE_LIMIT},
        "control_rate_hz": 1.0 / (control.physics_dt * control.substeps),
        "physics_dt": control.physics_dt,
        "substeps": control.substeps,
        "selector": {"advantage": controller.advantage, "band_rad": controller.band,
                     "roll_convention": ROLL_CONVENTION, "rule": SELECTOR_RULE if controller.composite else None},
        "run": {"run_id": manifest.run_id, "manifest_sha256": file_sha256(manifest_path),
                "config_hash": manifest.config_hash, "policy_source": _relative(controller.policy_source, run_dir),
                "composite_source": None if controller.composite_source is None
                else _relative(controller.composite_source, run_dir)},
        "agile_version": metadata.version("agile-cli"),
        "code_version": code_version(),
        "torch_version": torch.__version__,
        "exported_at": utc_now_iso(),
    }
