"""Export of the deployable controller: parity with PyTorch, metadata, plain policy, errors, CLI."""

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import typer

from typer.testing import CliRunner

from agile_cli.cli.export_cmds import register
from agile_cli.cli.app import AgileGroup
from agile_cli.control.composite import MirrorWorldPolicy, composite_payload, deterministic_policy
from agile_cli.env.observation import ACTION_SIZE, OBS_LAYOUT, OBS_SIZE
from agile_cli.export.controller import (
    INPUT_NAMES,
    METADATA_FILE,
    MODEL_FILES,
    ONNX_OPSET,
    OUTPUT_NAMES,
    PARITY_FILE,
    ExportError,
    export_controller,
)
from agile_cli.export.parity import PARITY_TOLERANCE, ExportedController, load_exported, verify_export
from agile_cli.pipeline.runs import start_training
from agile_cli.rl.config import resolve_config
from agile_cli.robot import a1
from agile_cli.robot.layout import JOINT_NAMES
from agile_cli.run.layout import COMPOSITE_FILE
from agile_cli.run.run import load_policy, read_run_config, resolved_dict
from agile_cli.run.stages import mark_complete, marker_path, stage_dir
from agile_cli.tracking.manifest import RunManifest

ADVANTAGE = "right"  # chosen by the test: the weak side is then "left side down" (roll < 0)
BAND = 0.05
LATENCY_CALLS = 200  # the CLI times 1000; the tests only need the numbers to exist
GRAVITY = OBS_LAYOUT.slice("gravity")


def needs(fmt: str) -> None:
    """Skip where the runtime of `fmt` (the optional `export` extra) is not installed."""
    if fmt == "onnx":
        pytest.importorskip("onnx")
        pytest.importorskip("onnxruntime")


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory) -> Path:
    """A smoke-trained run with no mirror stage: one epoch is enough for the export."""
    run = tmp_path_factory.mktemp("export") / "run"
    start_training(resolve_config("smoke", overrides=["epochs=1"]), run)
    return run


def add_mirror_stage(run: Path, actor_scale: float = 1.0) -> None:
    """The mirror stage's output built directly, with the test's advantage side.

    actor_scale != 1 stores a composite whose weights differ from the run's policy.
    """
    actor, cfg, source = load_policy(run)
    with torch.no_grad():
        for p in actor.net.parameters():
            p.mul_(actor_scale)
    out = stage_dir(run, "mirror")
    out.mkdir(parents=True, exist_ok=True)
    payload = composite_payload(actor, ADVANTAGE, BAND, resolved_dict(cfg), policy_source=source,
                                impact_test={"result": ADVANTAGE})
    torch.save(payload, out / COMPOSITE_FILE)
    mark_complete(run, "mirror", "test-inputs", "test-config", [out / COMPOSITE_FILE])


@pytest.fixture(scope="module")
def composite_run(trained_run, tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("export-composite") / "run"
    shutil.copytree(trained_run, run)
    add_mirror_stage(run)
    return run


def obs_with_roll(rolls: list[float]) -> np.ndarray:
    """Random observations whose gravity block is that of a trunk rolled by `rolls` (rad):
    g = (0, -sin r, -cos r) gives roll = atan2(-g_y, -g_z) = r."""
    rng = np.random.default_rng(0)
    obs = rng.normal(0.0, 0.5, size=(len(rolls), OBS_SIZE)).astype(np.float32)
    r = np.asarray(rolls)
    obs[:, GRAVITY] = np.stack([np.zeros_like(r), -np.sin(r), -np.cos(r)], axis=1)
    return obs


@pytest.mark.parametrize("fmt", ["onnx", "pt2"])
def test_composite_export_matches_pytorch_through_selector_switches(composite_run, fmt):
    needs(fmt)
    result = export_controller(composite_run, fmt)
    assert result["controller"] == "composite" and Path(result["model"]).name == MODEL_FILES[fmt]
    assert marker_path(composite_run, "export").exists()
    report = verify_export(composite_run, latency_calls=LATENCY_CALLS)
    assert report["format"] == fmt and report["controller"] == "composite"
    assert report["max_abs_diff"] <= PARITY_TOLERANCE
    assert report["state_mismatches"] == 0
    assert report["switches"] >= 1
    assert report["passed"]
    latency = report["latency"]["exported"]
    assert latency["calls"] == LATENCY_CALLS and 0 < latency["median_ms"] <= latency["p99_ms"]


@pytest.mark.parametrize("fmt", ["onnx", "pt2"])
def test_exported_model_carries_the_selector_state_explicitly(composite_run, fmt):
    """Right advantage: roll < -band is the weak side (mirror network), inside the band the
    state passed in decides, for any batch size."""
    needs(fmt)
    export_controller(composite_run, fmt)
    model, _meta = load_exported(stage_dir(composite_run, "export"))
    actor, _cfg, _source = load_policy(composite_run)
    policy = deterministic_policy(actor)
    obs = obs_with_roll([-0.3, 0.0, 0.0, 0.3, 0.02])
    action, state = model(obs, np.array([0.0, 0.0, 1.0, 1.0, 1.0], dtype=np.float32))
    assert action.shape == (5, ACTION_SIZE) and action.dtype == np.float32
    assert state.tolist() == [1.0, 0.0, 1.0, 0.0, 1.0]
    with torch.no_grad():
        mirror = MirrorWorldPolicy(policy)(torch.from_numpy(obs)).numpy()
        plain = policy(torch.from_numpy(obs)).numpy()
    expected = np.where(state[:, None] != 0, mirror, plain)
    np.testing.assert_allclose(action, expected, rtol=0, atol=PARITY_TOLERANCE)
    single_action, single_state = model(obs[:1], np.zeros(1, dtype=np.float32))
    assert single_action.shape == (1, ACTION_SIZE) and single_state.tolist() == [1.0]


def test_metadata_states_the_deployment_constants(composite_run):
    needs("onnx")
    result = export_controller(composite_run, "onnx")
    meta = json.loads(Path(result["metadata"]).read_text())
    cfg = read_run_config(composite_run)
    control = cfg.env.control
    manifest_path = composite_run / "manifest.json"
    assert meta["format"] == "onnx" and meta["opset"] == ONNX_OPSET and meta["controller"] == "composite"
    assert meta["model_sha256"] == hashlib.sha256(Path(result["model"]).read_bytes()).hexdigest()
    assert [i["name"] for i in meta["inputs"]] == list(INPUT_NAMES)
    assert [o["name"] for o in meta["outputs"]] == list(OUTPUT_NAMES)
    assert meta["inputs"][0]["shape"] == ["batch", OBS_SIZE] and meta["outputs"][0]["shape"] == ["batch", ACTION_SIZE]
    assert meta["observation"]["blocks"] == OBS_LAYOUT.as_dict()
    assert list(meta["observation"]["blocks"]) == [name for name, _ in OBS_LAYOUT.blocks]  # in order
    assert meta["joint_order"] == list(JOINT_NAMES)
    assert meta["theta0"] == a1.standing_joint_positions().tolist()
    drive = meta["drive"]
    assert (drive["kp"], drive["kd"], drive["action_scale"]) == (control.kp, control.kd, control.action_scale)
    assert drive["torque_limit"] == a1.TORQUE_LIMIT
    assert meta["physics_dt"] == a1.PHYSICS_DT and meta["substeps"] == control.substeps
    assert meta["control_rate_hz"] == pytest.approx(50.0)
    assert meta["selector"]["advantage"] == ADVANTAGE and meta["selector"]["band_rad"] == BAND
    assert "atan2(-g_y, -g_z)" in meta["selector"]["roll_convention"]
    assert meta["run"]["manifest_sha256"] == hashlib.sha256(manifest_path.read_bytes()).hexdigest()
    assert meta["run"]["config_hash"] == RunManifest.load(manifest_path).config_hash
    assert meta["run"]["composite_source"] == f"mirror/{COMPOSITE_FILE}"
    assert meta["agile_version"]


def test_stage_skips_when_complete_and_keeps_one_model_per_folder(composite_run):
    needs("onnx")
    export_controller(composite_run, "pt2")
    assert export_controller(composite_run, "pt2", log=lambda _msg: None)["skipped"]
    export_controller(composite_run, "onnx", log=lambda _msg: None)
    names = {p.name for p in stage_dir(composite_run, "export").iterdir()}
    assert MODEL_FILES["onnx"] in names and MODEL_FILES["pt2"] not in names


@pytest.mark.parametrize("fmt", ["onnx", "pt2"])
def test_run_without_mirror_stage_exports_the_plain_policy(trained_run, tmp_path, fmt):
    needs(fmt)
    result = export_controller(trained_run, fmt, out_dir=tmp_path)
    meta = json.loads((tmp_path / METADATA_FILE).read_text())
    assert result["controller"] == meta["controller"] == "policy"
    assert meta["selector"]["advantage"] is None and meta["selector"]["band_rad"] is None
    model = ExportedController(tmp_path / MODEL_FILES[fmt], fmt)
    obs = obs_with_roll([-0.3, 0.0, 0.3])
    action, state = model(obs, np.ones(3, dtype=np.float32))
    assert state.tolist() == [0.0, 0.0, 0.0]  # the mirror network never acts
    actor, _cfg, _source = load_policy(trained_run)
    with torch.no_grad():
        np.testing.assert_allclose(action, actor.act(torch.from_numpy(obs)).numpy(), rtol=0, atol=PARITY_TOLERANCE)
    report = verify_export(trained_run, tmp_path, latency_calls=LATENCY_CALLS)
    assert report["passed"] and report["controller"] == "policy" and report["switches"] == 0
    assert not marker_path(trained_run, "export").exists()  # out_dir: no stage of the run


def test_clear_errors(trained_run, tmp_path):
    with pytest.raises(ExportError, match="unknown export format 'tflite'"):
        export_controller(trained_run, "tflite")
    with pytest.raises(ExportError, match="not a run directory"):
        export_controller(tmp_path, "pt2")


def test_composite_from_another_policy_is_refused(trained_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(trained_run, run)
    add_mirror_stage(run, actor_scale=0.5)
    with pytest.raises(ExportError, match="not the run's current policy"):
        export_controller(run, "pt2")


def test_cli_exports_checks_and_writes_parity(composite_run):
    app = typer.Typer(cls=AgileGroup)  # the agile group: AgileError -> one error line

    @app.callback()
    def main() -> None:
        """A group, so the single registered command keeps its name."""

    register(app)
    done = CliRunner().invoke(app, ["export-controller", str(composite_run), "--format", "pt2", "--json"])
    assert done.exit_code == 0, done.output
    out = json.loads(done.output)
    assert out["export"]["format"] == "pt2" and out["parity"]["passed"]
    parity = json.loads((stage_dir(composite_run, "export") / PARITY_FILE).read_text())
    assert parity["switches"] == out["parity"]["switches"] >= 1
    assert parity["latency"]["exported"]["calls"] >= 1000
    bad = CliRunner().invoke(app, ["export-controller", str(composite_run), "--format", "tflite"])
    assert bad.exit_code == 2 and "Invalid value for '--format'" in bad.output and "'onnx', 'pt2'" in bad.output


def test_a_run_with_the_filtered_tracking_error_exports_its_longer_observation(tmp_path):
    """Trained with `env.observation.tracking_error_lowpass_s`, clipped, (and train-time symmetry, whose
    maps then span 51 values): the composite exports with 51 inputs, passes parity on the
    env's own observations, and the metadata says how the robot keeps the filter."""
    run = tmp_path / "run"
    start_training(resolve_config("smoke", overrides=["epochs=1", "env.observation.tracking_error_lowpass_s=0.5",
                                                      "env.observation.tracking_error_lowpass_clip=0.3",
                                                      'symmetry="loss"']), run)
    add_mirror_stage(run)
    result = export_controller(run, "pt2")
    meta = json.loads(Path(result["metadata"]).read_text())
    assert meta["inputs"][0]["shape"] == ["batch", 51] and meta["observation"]["size"] == 51
    assert list(meta["observation"]["blocks"])[-1] == "tracking_error_lowpass"
    lowpass = meta["observation"]["tracking_error_lowpass"]
    assert lowpass["time_constant_s"] == 0.5 and lowpass["gain"] == pytest.approx(1 - np.exp(-0.02 / 0.5))
    assert "m = 0 at start and after a reset" in lowpass["rule"] and "clipped to [-clip, clip]" in lowpass["rule"]
    assert lowpass["clip"] == 0.3
    report = verify_export(run, latency_calls=LATENCY_CALLS)
    assert report["passed"], report
