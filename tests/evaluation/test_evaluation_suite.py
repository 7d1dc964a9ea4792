"""The evaluation suite: signal analysis on hand-made sequences, every experiment at a tiny
size with a scripted stand-still controller, the report and MCAP writer, controller
loading from a run directory, and the video fallback."""

import dataclasses
import json
import sys

import mujoco
import numpy as np
import pytest
import torch
from mcap.reader import make_reader

from agile_cli.env.config import EnvConfig
from agile_cli.env.observation import ACTION_SIZE, OBS_LAYOUT, OBS_SIZE
from agile_cli.errors import AgileError
from agile_cli.choices import TERRAINS as TERRAIN_NAMES
from agile_cli.evaluation import experiments as ex
from agile_cli.evaluation.suite import make_controller
from agile_cli.run.controller import ControllerError
from agile_cli.evaluation.foxglove import SCHEMAS
from agile_cli.evaluation.report import write_report
from agile_cli.evaluation.signals import first_sustained, slip_speed, stepping_frequency, touchdown_speeds, touchdowns, turn_time
from agile_cli.evaluation.suite import EXPERIMENTS, SuiteError, run_experiments, run_suite
from agile_cli.evaluation.video import render_clips
from agile_cli.pipeline.runs import write_config_toml
from agile_cli.rl.actor_critic import ActorMean
from agile_cli.rl.checkpoint import save_checkpoint
from agile_cli.rl.config import resolve_config
from agile_cli.robot import a1
from agile_cli.robot.layout import LEGS, joint_index
from agile_cli.run.layout import COMPOSITE_FILE
from agile_cli.run.run import resolved_dict
from scripted_controllers import StandStill

PHYSICS_DT = 0.005
SETTLE = dict(settle_s=0.5)
TINY = {
    "linear_speed": dict(envs=2, speeds=(1.0, 2.0), stage_s=0.5, **SETTLE),
    "angular_speed": dict(envs_per_rate=1, rates=(-1.0, 1.0), max_turn_s=1.0, **SETTLE),
    "omnidirectional": dict(envs=4, duration_s=1.0, accelerate_s=0.5, **SETTLE),
    "foot_trajectories": dict(envs_per_speed=1, speeds=(0.5, 2.0), duration_s=1.0, measure_s=0.5, **SETTLE),
    "command_grid": dict(points=2, envs_per_cell=1, walk_s=0.5, hold_s=1.0, accelerate_s=0.5, **SETTLE),
    "disturbance": dict(envs_per_case=2, push_speeds=(0.3,), force_s=0.5, observe_s=2.0, accelerate_s=0.5,
                        window_s=0.2, **SETTLE),
    "roll_recovery": dict(envs_per_case=2, observe_s=1.5, accelerate_s=0.5, window_s=0.2, **SETTLE),
    "drop": dict(envs_per_case=2, lift_s=0.5, walk_s=0.5, observe_s=2.0, after_s=0.5, **SETTLE),
    "terrains": dict(envs_per_terrain=2, terrains=("flat", "slippery"), duration_s=1.0, accelerate_s=0.5, **SETTLE),
    "breaking_points": dict(robots_per_speed=2, step_rises=(0.05, 0.15), slope_angles=(15.0,), speeds=(1.0,),
                            terrain_seeds=(101,), duration_s=1.0, accelerate_s=0.5, **SETTLE),
    "energy": dict(envs_per_speed=1, speeds=(0.0, 1.0), ramp_s=1.0, hold_s=0.5, measure_s=0.5, window_s=0.5, **SETTLE),
    "rope": dict(envs_per_turn=1, straight_s=2.0, turn_s=1.0, rest_s=1.0, **SETTLE),
}


@pytest.fixture(scope="module")
def results() -> dict[str, ex.ExperimentResult]:
    out, _ = run_experiments(StandStill(), EnvConfig(threads=2), list(EXPERIMENTS), overrides=TINY, log=lambda _: None)
    return {r.name: r for r in out}


def make_run(root):
    """A run directory with a smoke config and an untrained policy."""
    cfg = resolve_config("smoke", None, [], seed=0)
    run = root / "run"
    (run / "train").mkdir(parents=True)
    write_config_toml(run / "config.toml", cfg)
    torch.manual_seed(0)
    actor = ActorMean(OBS_SIZE, ACTION_SIZE, tuple(cfg.network.hidden), cfg.ppo.init_noise_std)
    save_checkpoint(run / "train" / "policy.pt", {"actor": actor.state_dict()})
    return run, cfg, actor


# ------------------------------------------------------------------ signals
def test_touchdowns_and_stepping_frequency_of_a_hand_made_gait():
    steps = int(2.0 / PHYSICS_DT)
    k = np.arange(steps)  # physics steps of 5 ms
    contact = np.ones((steps, 1, 4), dtype=bool)
    contact[:, 0, 0] = (k % 80) < 40  # trot-like: 0.2 s stance, 0.2 s swing
    contact[:, 0, 1] = ((k + 40) % 80) < 40  # the diagonal partner, half a period later
    contact[100:102, 0, 2] = False  # 10 ms of chatter: not a step
    contact[200:210, 0, 3] = False  # exactly MIN_AIR_S (50 ms) in the air: a step
    events = touchdowns(contact, PHYSICS_DT)
    np.testing.assert_array_equal(np.flatnonzero(events[:, 0, 0]), [80, 160, 240, 320])  # none at t = 0
    np.testing.assert_array_equal(np.flatnonzero(events[:, 0, 1]), [40, 120, 200, 280, 360])
    assert not events[:, 0, 2].any()
    np.testing.assert_array_equal(np.flatnonzero(events[:, 0, 3]), [210])
    # two feet at 2.5 Hz (from first to last touchdown), one never steps, one steps once in 2 s
    np.testing.assert_allclose(stepping_frequency(contact, PHYSICS_DT), [(2.5 + 2.5 + 0.0 + 0.5) / 4])
    assert stepping_frequency(np.ones((50, 3, 4), bool), PHYSICS_DT).tolist() == [0.0, 0.0, 0.0]


def test_touchdown_and_slip_speeds():
    contact = np.zeros((20, 2, 1), dtype=bool)
    contact[12:, 0, 0] = True  # robot 0 lands at sample 12 (after 60 ms in the air); robot 1 never does
    vz = np.zeros((20, 2, 1))
    vz[:12, 0, 0] = -0.8  # falling at 0.8 m/s until the landing
    np.testing.assert_allclose(touchdown_speeds(contact, vz, PHYSICS_DT), [0.8, np.nan])
    vxy = np.zeros((20, 2, 1, 2))
    vxy[12:, 0, 0] = [0.3, 0.4]  # sliding at 0.5 m/s while in contact
    np.testing.assert_allclose(slip_speed(contact, vxy), [0.5, np.nan])


def test_first_sustained_and_turn_time():
    ok = np.array([[0, 1, 1], [1, 1, 0], [1, 1, 1], [1, 0, 1]], dtype=bool)
    assert first_sustained(ok, 2).tolist() == [1, 0, 2]
    assert first_sustained(ok, 5).tolist() == [-1, -1, -1]
    dt = 0.02
    time = np.arange(500) * dt
    yaw = np.angle(np.exp(1j * np.stack([1.0 * time, -2.0 * time, 0.1 * time], 1)))  # wrapped like a real heading
    np.testing.assert_allclose(turn_time(yaw, dt, np.array([1, -1, 1])), [2 * np.pi, np.pi, np.nan], atol=dt)
    # a turn the wrong way never completes, however far it goes
    assert np.isnan(turn_time(yaw, dt, np.array([-1, 1, -1]))).all()


def test_a_robot_turning_against_the_command_fails_fig_1b():
    dt = 0.02
    time = np.arange(600) * dt
    yaw = np.angle(np.exp(1j * np.stack([1.0 * time, -1.0 * time, 1.0 * time], 1)))  # left, right, left
    rate = np.array([1.0, 1.0, -1.0])  # commanded: left, left, right
    alive = np.ones_like(yaw, dtype=bool)
    turns = ex.analyse_turns(yaw, alive, rate, dt)
    assert turns["completed"].tolist() == [True, False, False]
    assert turns["wrong_direction"].tolist() == [False, True, True]
    np.testing.assert_allclose(turns["turn_time_s"][0], 2 * np.pi, atol=dt)
    assert np.isnan(turns["turn_time_s"][1:]).all()
    alive[100:, 0] = False  # fell before completing its turn
    assert not ex.analyse_turns(yaw, alive, rate, dt)["completed"][0]


def test_foot_sensors_measure_in_the_trunk_frame():
    model = a1.build_model()
    data = mujoco.MjData(model)
    data.qpos[:] = a1.standing_qpos(model)
    data.qpos[3:7] = np.array([0.95, 0.1, 0.05, 0.3]) / np.linalg.norm([0.95, 0.1, 0.05, 0.3])  # tilted and turned
    data.qpos[7:] += 0.2
    mujoco.mj_forward(model, data)
    converted = data.sensordata[a1.SENSOR_SLICES["foot_pos"]].reshape(4, 3)
    trunk = data.xmat[1].reshape(3, 3)
    sites = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"{leg}_foot") for leg in LEGS]
    np.testing.assert_allclose(converted, (data.site_xpos[sites] - data.xpos[1]) @ trunk, atol=1e-12)


# ------------------------------------------------------------------ experiments
def test_linear_speed_of_a_standing_robot(results):
    r = results["linear_speed"]
    assert np.abs(r.series["stage_mean_mps"]).max() < 0.1  # it does not move ...
    assert r.summary["highest_tracked_command_median_mps"] == 0.0  # ... so no stage is tracked
    assert r.summary["fallen"] == 0.0 and r.summary["leg_collision"] == 0.0
    assert [g["command_mps"] for g in r.groups] == [1.0, 2.0] and all(g["tracked"] == 0.0 for g in r.groups)
    steps = r.series["time_s"].shape[0]
    assert steps == 1 + 2 * 25 and r.series["command_mps"][-1] == 2.0 and r.series["command_mps"][0] == 0.0
    assert r.series["stage_mean_mps"].shape == (2, 2)


class OpenLoopTrot:
    """Scripted diagonal-pair trot: each leg's thigh and knee flex on a half sine, pairs half a period apart."""

    def __init__(self, hz: float, dt: float = 0.02):
        self.hz, self.dt, self.step = hz, dt, 0

    def reset(self, mask: np.ndarray) -> None:
        self.step = 0

    def act(self, obs: np.ndarray) -> np.ndarray:
        phase = 2 * np.pi * self.hz * self.step * self.dt
        self.step += 1
        action = np.zeros((obs.shape[0], ACTION_SIZE))
        for leg, offset in (("FR", 0.0), ("RL", 0.0), ("FL", np.pi), ("RR", np.pi)):
            lift = max(0.0, np.sin(phase + offset))
            action[:, joint_index(leg, "thigh")] = lift
            action[:, joint_index(leg, "calf")] = -2.0 * lift
        return action


def test_stepping_frequency_of_a_scripted_trot_in_simulation():
    r = ex.foot_trajectories(OpenLoopTrot(2.5), EnvConfig(threads=2), envs_per_speed=1, speeds=(0.5, 2.0),
                             duration_s=3.0, measure_s=2.0, settle_s=0.5)
    for g in r.groups:
        assert g["fallen"] == 0.0 and abs(g["stepping_frequency_hz"] - 2.5) < 0.15
    assert r.summary["low_step_height_m"] > 0.02  # the feet leave the ground


def test_angular_speed_of_a_standing_robot(results):
    r = results["angular_speed"]
    assert r.summary["completed"] == 0.0 and np.isnan(r.summary["ratio_to_command_median"])
    assert r.summary["wrong_direction"] == 0.0  # it does not turn at all
    assert all(np.isnan(g["turn_time_s"]) for g in r.groups)
    assert r.series["paths_m"].shape == (2, 51, 2) and np.abs(r.series["paths_m"]).max() < 0.1
    assert [e.label for e in r.episodes] == ["angular_speed/left_turn", "angular_speed/right_turn"]


def test_foot_trajectories_of_a_standing_robot(results):
    r = results["foot_trajectories"]
    assert [g["stepping_frequency_hz"] for g in r.groups] == [0.0, 0.0]
    feet = r.series["feet_low_m"]
    assert feet.shape == (25 * 4, 4, 3)  # 0.5 s of physics steps, 4 feet, xyz
    x, z = feet[..., 0].mean(axis=0), feet[..., 2].mean(axis=0)
    assert (x[:2] > 0.1).all() and (x[2:] < -0.1).all()  # FR, FL in front; RR, RL behind
    assert ((z > -0.35) & (z < -0.15)).all()  # below the trunk at standing height
    assert r.summary["low_step_length_m"] < 0.02
    with pytest.raises(ValueError, match="not among"):
        ex.foot_trajectories(StandStill(), EnvConfig(threads=2), speeds=(1.0,), trajectory_speeds=(3.0,))


def test_disturbance_push_recovery(results):
    r = results["disturbance"]
    push, force = r.groups
    assert push["case"] == "push 0.3 m/s" and push["survived"] == 1.0 and push["recovered"] == 1.0
    assert r.summary["push_survival"] == 1.0


def test_drop_of_a_standing_robot_lands_but_does_not_walk_on(results):
    """Negative control: zero actions survive the drop but never walk on after landing."""
    r = results["drop"]
    assert [g["case"].split(",")[0] for g in r.groups] == ["walking 1 m/s", "walking 1 m/s", "zero command"]
    assert r.summary["feet_touching_ground_while_held"] == 0.0
    height = r.series["height_m"]
    held = slice(1 + 25, 1 + 25 + 20)  # series from the walk's start: 0.5 s walking, then 0.4 s held
    assert np.allclose(height[held, :2], 0.7, atol=0.01)  # the paper's case: trunk at 0.7 m
    assert np.allclose(height[held, 2:4], 0.7 + a1.STANDING_HEIGHT, atol=0.01)  # feet 0.7 m up
    assert abs(r.summary["drop_forward_speed_after_landing_mps"] or 0.0) < 0.2  # it stands, it does not walk
    assert r.summary["drop_walks_on"] == 0.0
    recovery = r.summary["drop_recovery_time_median_s"]
    fall_time = np.sqrt(2 * (0.7 - 0.35) / 9.81)  # until the feet (~35 cm below the trunk) land
    assert recovery is None or np.isnan(recovery) or recovery > fall_time
    episode = r.episodes[0]
    assert not episode.foot_contact[50:70].any()  # in the air while held ...
    assert episode.foot_contact[70:].any()  # ... on the ground after the drop


def test_terrains_tracking_error_of_a_standing_robot(results):
    r = results["terrains"]
    assert [g["terrain"] for g in r.groups] == ["flat", "slippery"]
    for g in r.groups:
        assert g["survived"] == 1.0
        assert abs(g["tracking_error_mps"] - 1.0) < 0.1  # commanded 1 m/s, stands still
        assert g["stepping_frequency_hz"] == 0.0 and abs(g["distance_m"]) < 0.1
    assert r.series["mean_vx_mps"].shape == (51, 2)


def test_energy_of_a_standing_robot(results):
    r = results["energy"]
    for g in r.groups:
        assert 5.0 < g["torque_sum_nm"] < 200.0  # holding the body up costs torque
        assert np.isnan(g["touchdown_speed_mps"]) and g["stepping_frequency_hz"] == 0.0
    command = r.series["ramp_command_mps"]
    assert len(command) == 3 and command[0] > command[1] > command[2] == 0.0


def test_rope_law_and_force():
    c = np.array([[1.0, -0.5, 0.7]])
    np.testing.assert_allclose(ex.rope_command(c, np.zeros((1, 2)), np.array([2.0, 2.0])), [[ex.ROPE_DECAY, -0.5 * ex.ROPE_DECAY, 0.0]])
    follow = ex.rope_command(c, c[:, :2], np.array([2.0, 2.0]))  # body moving as commanded: the command fades
    np.testing.assert_allclose(follow[0, :2], (ex.ROPE_DECAY + ex.ROPE_GAIN) * c[0, :2])
    assert ex.rope_command(np.zeros((1, 3)), np.array([[50.0, 0.0]]), np.array([2.0, 1.0]))[0, 0] == 2.0
    trunk = np.zeros((3, 2))
    pull = np.array([[0.3, 0.0], [0.0, ex.ROPE_SLACK + 0.2], [-10.0, 0.0]])
    force = ex.rope_force(trunk, pull)
    np.testing.assert_allclose(force, [[0, 0, 0], [0, ex.ROPE_STIFFNESS * 0.2, 0], [-ex.ROPE_MAX_FORCE, 0, 0]])


def test_rope_pull_drags_a_zero_action_robot_along_but_it_does_not_follow(results):
    """Negative control: a robot that ignores its command is dragged as far with the mode
    as without it (the baseline), so the mode earns nothing and the check fails."""
    r = results["rope"]
    assert [(g["mode"], g["turn"]) for g in r.groups] == [("mode", "left"), ("mode", "right"),
                                                         ("baseline (command 0)", "left"), ("baseline (command 0)", "right")]
    for g in r.groups:
        assert g["survived"] == 1.0
        assert 0.05 < g["follow_ratio"] < 1.0  # pulled toward the pull point, but it does not walk
    assert r.groups[0]["peak_command_mps"] > 0.0  # the command followed the induced velocity ...
    assert r.groups[2]["peak_command_mps"] == 0.0  # ... and stayed 0 in the baseline
    assert abs(r.summary["follow_ratio_earned_by_mode"]) < 0.1
    assert r.summary["follows_rope"] is False
    paths = r.series["robot_paths_m"]
    assert paths.shape == (2, 201, 2) and paths[:, -1, 0].min() > 0.1  # moved forward along the first leg
    assert r.episodes[0].markers["pull_point"].shape == (225, 3)


def test_omnidirectional_tracking_of_a_standing_robot_fails(results):
    r = results["omnidirectional"]
    command = r.series["command"]
    # it stands: the error is about the commanded speed itself, far above the 0.25 m/s target
    np.testing.assert_allclose(r.series["xy_error_mps"], np.linalg.norm(command[:, :2], axis=1), atol=0.1)
    assert r.summary["xy_error_mps"] > 0.25 and r.summary["fall_rate"] == 0.0


def test_standing_robot_has_no_knee_contacts_and_no_leg_collisions(results):
    r = results["linear_speed"]
    assert r.summary["knee_contact_step_share_up_to_2_mps"] == 0.0
    assert r.summary["leg_collision"] == 0.0 and r.summary["feet_too_close"] == 0.0


class Kneel(StandStill):
    """Thighs turned straight down (0.9 -> 0.1 rad), calves kept folded at the standing
    angle: the knees become the lowest points and the trunk rests on them."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        action = np.zeros((obs.shape[0], ACTION_SIZE))
        for leg in LEGS:
            action[:, joint_index(leg, "thigh")] = -3.2  # x action scale 0.25 = -0.8 rad
        return action


def test_a_kneeling_robot_fails_the_knee_contact_share():
    """Negative control of `knee_contact_step_share_up_to_2_mps` (target <= 0.02)."""
    r = ex.linear_speed_tracking(Kneel(), EnvConfig(threads=2), **TINY["linear_speed"])
    assert r.summary["knee_contact_step_share_up_to_2_mps"] > 0.5 and r.summary["fallen"] == 0.0


def test_a_stiff_standing_robot_does_not_survive_the_strong_pushes():
    """Negative control of `push_survival` (target >= 0.9): the zero-action drive holds its
    pose but does not step, so the 2 m/s pushes of the experiment topple it."""
    r = ex.anti_disturbance(StandStill(), EnvConfig(threads=2), envs_per_case=4, push_speeds=(2.0,),
                                 force_s=0.5, observe_s=2.0, settle_s=0.5, gaits=("stand",), roll_rates=())
    assert r.summary["push_survival"] < 0.9


def test_leg_distance_sensors_see_crossing_legs():
    """Front and rear thighs swung toward each other until they touch: the sensors read <= 0
    while the model's legs, which collide only with the ground, pass through each other."""
    model = a1.build_model(leg_distance_sensors=True)
    data = mujoco.MjData(model)
    data.qpos[:] = a1.standing_qpos(model)
    mujoco.mj_forward(model, data)
    apart = data.sensordata[a1.LEG_DISTANCE_SLICE]
    assert (apart > 0.02).all()
    data.qpos[7 + joint_index("FR", "thigh")] = 1.4  # front right thigh swung back ...
    data.qpos[7 + joint_index("RR", "thigh")] = -1.4  # ... rear right thigh swung forward
    data.qpos[7 + joint_index("FR", "calf")] = data.qpos[7 + joint_index("RR", "calf")] = -0.9
    mujoco.mj_forward(model, data)
    crossed = data.sensordata[a1.LEG_DISTANCE_SLICE]
    right = [i for i, (g1, _) in enumerate(a1.LEG_DISTANCE_PAIRS) if g1.startswith("FR")]
    assert crossed[right].min() <= 0.0 and (crossed[[i for i in range(8) if i not in right]] > 0.02).all()
    assert data.ncon == 0  # detected, not simulated: no contact was created


# ------------------------------------------------------------------ report, MCAP
def test_report_metrics_figures_and_mcap(results, tmp_path):
    ordered = [results[name] for name in EXPERIMENTS]
    paths = write_report(ordered, tmp_path, context={"run": "tiny", "controller": "stand-still"})
    report = paths["report"].read_text()
    for r in ordered:
        assert f"## {r.title}" in report and f"]({r.name}.png)" in report
        assert (tmp_path / f"{r.name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = paths["metrics"].read_text()
    assert "NaN" not in text
    metrics = json.loads(text)
    assert list(metrics["experiments"]) == list(EXPERIMENTS)
    assert metrics["experiments"]["angular_speed"]["summary"]["ratio_to_command_median"] is None

    with paths["mcap"].open("rb") as f:
        decoded = [(schema.name, channel.topic, message.log_time, json.loads(message.data))
                   for schema, channel, message in make_reader(f).iter_messages()]
    assert {name for name, *_ in decoded} == set(SCHEMAS)
    assert {"foxglove.FrameTransform", "foxglove.PoseInFrame"} <= set(SCHEMAS)
    episode = results["linear_speed"].episodes[0]
    joints = [m for name, topic, _, m in decoded if topic == "/linear_speed/robot0/joints"]
    assert len(joints) == episode.steps and len(joints[0]["positions"]) == 12
    np.testing.assert_allclose(joints[-1]["positions"], episode.joint_pos[-1])
    tf = next(m for name, topic, _, m in decoded if name == "foxglove.FrameTransform")
    assert set(tf) == {"timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"}
    assert set(tf["rotation"]) == {"x", "y", "z", "w"} and tf["parent_frame_id"] == "world"
    rope = [m for _, topic, _, m in decoded if topic == "/rope/left_turn/pull_point"]
    assert len(rope) == results["rope"].episodes[0].steps
    # episodes are laid end to end: every topic's times lie after the previous episode's
    spans = {}
    for _, topic, t, _ in decoded:
        label = topic.rsplit("/", 1)[0]
        lo, hi = spans.get(label, (t, t))
        spans[label] = (min(lo, t), max(hi, t))
    ordered_spans = sorted(spans.values())
    assert all(a[1] < b[0] for a, b in zip(ordered_spans, ordered_spans[1:]))


# ------------------------------------------------------------------ controllers, suite
def test_composite_controller_errors_and_loading(tmp_path):
    run, cfg, actor = make_run(tmp_path)
    with pytest.raises(ControllerError, match=r"mirror/composite\.pt does not exist.*mirror stage"):
        make_controller(run, "composite")
    with pytest.raises(ControllerError, match="unknown controller"):
        make_controller(run, "mpc")

    from agile_cli.run.stages import mark_complete
    from agile_cli.control.composite import composite_payload

    composite_file = run / "mirror" / COMPOSITE_FILE
    composite_file.parent.mkdir()
    stale = ActorMean(OBS_SIZE, ACTION_SIZE, tuple(cfg.network.hidden), cfg.ppo.init_noise_std)  # another policy
    torch.save(composite_payload(stale, "left", 0.05, resolved_dict(cfg), policy_source="old", impact_test={}),
               composite_file)
    mark_complete(run, "mirror", "test", "test", [composite_file])
    with pytest.raises(AgileError, match="not the run's current policy"):  # refused as export refuses it
        make_controller(run, "composite")
    torch.save(composite_payload(actor, "left", 0.05, resolved_dict(cfg), policy_source="test", impact_test={}),
               composite_file)
    composite, _, source = make_controller(run, "composite")
    policy, _, _ = make_controller(run, "policy")
    assert source.endswith("mirror/composite.pt")
    upright = np.random.default_rng(0).normal(0.0, 0.3, (3, OBS_SIZE))
    upright[:, OBS_LAYOUT.slice("gravity")] = [0.0, 0.0, -1.0]  # no roll: the selector keeps the original network
    for n in (3, 2):  # a reset with another batch size resizes the selector
        composite.reset(np.ones(n, bool))
        actions = composite.act(upright[:n])
        assert actions.shape == (n, 12)
        np.testing.assert_allclose(actions, policy.act(upright[:n]), atol=1e-5)


def test_run_suite_writes_the_evaluate_folder(tmp_path):
    run, _, _ = make_run(tmp_path)
    with pytest.raises(SuiteError, match="unknown experiment"):
        run_suite(run, "policy", ["fig9"], log=lambda _: None)
    out = run_suite(run, "policy", ["linear_speed", "rope"], overrides=TINY, log=lambda _: None)
    folder = run / "evaluate"
    assert out["out_dir"] == folder and set(out["metrics"]) == {"linear_speed", "rope"}
    for name in ("report.md", "metrics.json", "episodes.mcap", "linear_speed.png", "rope.png"):
        assert (folder / name).exists()
    assert not (folder / "COMPLETE.json").exists()  # a partial suite does not complete the stage
    assert json.loads((folder / "metrics.json").read_text())["context"]["controller"] == "policy"


def test_run_suite_on_another_robot_description_reports_it_beside_the_stage(tmp_path):
    from agile_cli.robot.description import SECOND_DESCRIPTION

    run, _, _ = make_run(tmp_path)
    tiny = {**TINY, "flat_check": dict(envs_per_command=1, duration_s=1.0, settle_s=0.5)}
    out = run_suite(run, "policy", robot=SECOND_DESCRIPTION, overrides=tiny, log=lambda _: None)
    folder = run / "evaluate" / "robot-a1_independent-ideal-0ms"
    assert out["out_dir"] == folder and set(out["metrics"]) == {"linear_speed", "omnidirectional", "disturbance"}
    report = (folder / "report.md").read_text()
    assert "## The robot description" in report and "| friction cone | pyramidal | elliptic | yes |" in report
    assert "Flat check (1 robots per command" in report
    context = json.loads((folder / "metrics.json").read_text())["context"]
    assert context["robot"]["file"] == str(SECOND_DESCRIPTION.resolve())
    assert set(context["robot"]["flat_check"]) == {"0.5", "1.0", "1.5"}
    assert not (run / "evaluate" / "COMPLETE.json").exists() and not (run / "evaluate" / "report.md").exists()


def test_video_falls_back_without_an_opengl_backend(results, tmp_path):
    episode = results["linear_speed"].episodes[0]
    missing = render_clips([episode], tmp_path / "none", backends=("no-such-backend",))
    assert missing.backend is None and missing.files == [] and "no-such-backend" in missing.error
    per_step = ("position", "quat", "joint_pos", "joint_vel", "joint_torque", "command", "lin_vel", "ang_vel",
                "foot_pos", "foot_contact", "qpos", "xy_offset")
    short = dataclasses.replace(episode, **{name: getattr(episode, name)[:4] for name in per_step})  # 2 frames
    rendered = render_clips([short], tmp_path / "clips")
    if rendered.backend is None:
        pytest.skip(f"no offscreen OpenGL here: {rendered.error}")
    from PIL import Image

    assert [p.name for p in rendered.files] == ["linear_speed__robot0.gif"]
    assert Image.open(rendered.files[0]).n_frames == 2


def test_complete_suite_marks_the_stage_and_is_skipped_unless_forced(tmp_path):
    run, _, _ = make_run(tmp_path)
    first = run_suite(run, "policy", overrides=TINY, log=lambda _: None)
    assert first["skipped"] is False and (run / "evaluate" / "COMPLETE.json").exists()
    assert run_suite(run, "policy", overrides=TINY, force=False, log=lambda _: None)["skipped"] is True
    assert run_suite(run, "policy", overrides={**TINY}, seed=7, force=False, log=lambda _: None)["skipped"] is False


def test_every_figure_draws_its_results_series(results, tmp_path, monkeypatch):
    """A figure shows the numbers of its experiment: the linear-speed panel's measured line
    is the result's mean speed series, its command staircase the commanded speeds; every
    experiment's plot saves one figure with at least one drawn panel."""
    from agile_cli.evaluation import plots

    figures = {}
    real_save = plots.save_figure

    def keep(fig, out_dir, name):
        figures[name] = fig
        return real_save(fig, out_dir, name)

    for module in {EXPERIMENTS[name].plot.__module__ for name in EXPERIMENTS}:
        monkeypatch.setattr(sys.modules[module], "save_figure", keep)
    for name, experiment in EXPERIMENTS.items():
        path = experiment.plot(results[name], tmp_path)
        assert path == tmp_path / f"{name}.png" and path.stat().st_size > 1000
        assert any(ax.has_data() for ax in figures[name].axes), name
    s = results["linear_speed"].series
    lines = {line.get_label(): line for line in figures["linear_speed"].axes[0].get_lines()}
    np.testing.assert_allclose(lines["measured (mean of standing robots)"].get_ydata(), s["measured_mean_mps"])
    np.testing.assert_allclose(lines["command"].get_ydata(), s["command_mps"])


def test_every_strength_target_reads_a_key_its_experiment_reports(results):
    """The bench's targets (paper and skills sets) name summary keys the experiments really write,
    and a standing robot meets none of the skills ones."""
    from agile_cli.evaluation.targets import targets_of

    ALL_TARGETS = targets_of("paper") + targets_of("skills")
    SKILLS = targets_of("skills")

    tiny_terrains = TINY["terrains"]["terrains"]  # the tiny run walks these grounds only

    def measured(target) -> bool:
        per_terrain = target.experiment == "terrains" and target.key.split("_")[0] in TERRAIN_NAMES
        return not per_terrain or target.key.split("_")[0] in tiny_terrains

    targets = [t for t in ALL_TARGETS if measured(t)]
    assert len(targets) >= 19  # of 28: the tiny run skips the per-terrain targets of six grounds
    for target in targets:
        assert target.key in results[target.experiment].summary, target.name
    # every experiment's skills targets, taken together, fail a standing robot (an upper bound such as
    # "falls <= 5%" alone it meets; the tiny pushes of 0.3 m/s it survives: tests/evaluation/
    # test_disturbance_evaluation.py fails it at the real sizes)
    for experiment in {t.experiment for t in SKILLS} - {"disturbance"}:
        mine = [t for t in SKILLS if t.experiment == experiment and t in targets]
        assert not all(t.met(results[experiment].summary[t.key]) for t in mine), experiment


def test_the_transfer_conditions_write_the_folders_their_targets_read(tmp_path):
    """Each transfer condition's evaluation lands where its targets look (its folder is the
    suite's own label of its env), and a controller that barely walks meets none of the
    targets that ask for speed or tracking (the negative control)."""
    from agile_cli.evaluation.suite import variant_label, with_variant
    from agile_cli.evaluation.targets import read_targets, targets_of
    from agile_cli.evaluation.suite import run_transfer
    from agile_cli.evaluation.transfer import CONDITIONS, FLAT_SPEEDS

    run, _, _ = make_run(tmp_path)
    env = make_controller(run, "policy")[1]
    for condition in CONDITIONS:
        assert variant_label(with_variant(env, condition.actuator, condition.robot)) == condition.folder
    tiny = {**TINY, "flat_check": dict(envs_per_command=1, duration_s=1.0, settle_s=0.5)}
    written = run_transfer(run, "policy", seed=0, overrides=tiny, log=lambda _: None)
    assert sorted(written) == sorted(c.folder for c in CONDITIONS)
    rows = {r["target"]: r for r in read_targets(run / "evaluate", targets_of("transfer"))}
    assert all(r["value"] is not None for r in rows.values()), rows  # every key is written
    flat = json.loads((run / "evaluate" / CONDITIONS[0].folder / "metrics.json").read_text())["experiments"]["flat_check"]
    assert set(flat["summary"]) >= {f"{key}_mps_at_{v:.1f}" for v in FLAT_SPEEDS for key in ("abs_vx_err", "vx_bias")}
    for name in ("robot-a1_independent-ideal-20ms/linear_speed.top_speed_median_best_1s_mps",
                 "a1-20ms/linear_speed.top_speed_median_best_1s_mps",
                 "robot-a1_independent-ideal-20ms/flat_check.worst_abs_vx_err_mps"):
        assert not rows[name]["met"], rows[name]
