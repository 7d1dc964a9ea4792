"""Movie S4's disturbances (issue 20): pushes in 8 directions while standing, trotting and
running, roll impulses, the 45-50 deg roll on one foot (checked with MuJoCo's contacts),
the tilted drop with the feet 0.7 m up, and the negative controls of the new targets."""

import mujoco
import numpy as np
import pytest

from agile_cli.env.batched import A1Batch
from agile_cli.env.config import EnvConfig
from agile_cli.env.observation import ACTION_SIZE
from agile_cli.env import state_edits
from agile_cli.evaluation.experiments import disturbance, drop
from agile_cli.evaluation.experiments.roll import ROLL_RECOVERY, ROLL_RECOVERY_TARGET, roll_recovery, tilt_onto_one_foot
from agile_cli.evaluation.signals import tilt_deg
from agile_cli.env.core import body_frame_quantities, quat_to_rotmat, yaw_of
from agile_cli.robot import a1
from agile_cli.robot.layout import LEGS
from scripted_controllers import StandStill

SHORT = dict(accelerate_s=0.5, window_s=0.2, settle_s=0.5)  # the moving gaits need longer with a trained policy
# The suite-test size of the new experiment (TINY in test_evaluation_suite.py, once it is registered) ...
TINY_ROLL_RECOVERY = dict(envs_per_case=2, observe_s=1.5, **SHORT)
# ... and what TINY["disturbance"] may add to stay small.
TINY_DISTURBANCE_EXTRA = dict(SHORT)


def _cfg() -> EnvConfig:
    return EnvConfig(threads=2)


def _mujoco_ground_contacts(model: mujoco.MjModel, qpos: np.ndarray) -> list[str]:
    """Names of the robot geoms touching the ground in MuJoCo's collision pass."""
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_forward(model, data)
    names = []
    for c in data.contact[:data.ncon]:
        for g in (c.geom1, c.geom2):
            if model.geom_bodyid[g] != 0:
                names.append(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g))
    return names


# ------------------------------------------------------------------ roll recovery: the start state
def test_the_roll_start_state_rests_on_one_foot_with_three_in_the_air():
    sim = A1Batch(_cfg().nominal(6), seed=0)
    qpos = sim.qpos.copy()
    qpos[3:, 7:] += np.random.default_rng(1).uniform(-0.3, 0.3, (3, 12))  # mid-gait joint angles too
    roll = np.radians([45.0, -45.0, 50.0, -50.0, 47.0, -48.0])
    start, gap = tilt_onto_one_foot(sim.model, qpos, roll)
    sim.close()
    np.testing.assert_allclose(start[:, 7:], qpos[:, 7:])  # joints kept
    np.testing.assert_allclose(start[:, :2], qpos[:, :2])  # horizontal position kept
    tilt = tilt_deg(body_frame_quantities(start, np.zeros((6, 18)))["gravity"])
    assert ((tilt >= 45.0) & (tilt <= 52.0)).all()
    feet = {f"{leg}_foot" for leg in LEGS}
    for i in range(6):
        touching = _mujoco_ground_contacts(sim.model, start[i])
        assert len(touching) == 1 and touching[0] in feet, touching  # one foot, nothing else
        # the low side rests: + roll lifts the left side, so a right foot touches
        assert touching[0][1] == ("R" if roll[i] > 0 else "L"), touching
    assert (gap > 0.03).all()  # the other low-side foot is clearly in the air
    feet_down, others = state_edits.ground_contacts(sim.model, start)
    assert (feet_down.sum(axis=1) == 1).all() and (others == 0).all()


def test_set_attitude_puts_the_lowest_foot_at_the_height():
    sim = A1Batch(_cfg().nominal(2), seed=0)
    yaw = np.array([0.3, -2.0])
    out, _ = state_edits.set_attitude(sim.model, sim.qpos, yaw, np.radians([10.0, -10.0]), np.radians([-10.0, 5.0]), 0.7)
    data = mujoco.MjData(sim.model)
    for q in out:
        data.qpos[:] = q
        mujoco.mj_kinematics(sim.model, data)
        feet = [mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_foot") for leg in LEGS]
        assert data.geom_xpos[feet, 2].min() - a1.FOOT_RADIUS == pytest.approx(0.7, abs=1e-9)
    np.testing.assert_allclose(yaw_of(out[:, 3:7]), yaw, atol=1e-9)
    sim.close()


def test_a_stiff_robot_does_not_recover_from_the_roll():
    """Negative control of `roll_recovery` (target >= 0.9): zero actions topple from one foot."""
    r = roll_recovery(StandStill(), _cfg(), **TINY_ROLL_RECOVERY)
    assert r.name == "roll_recovery" and [g["case"] for g in r.groups] == ["standing, zero command", "trotting 1.5 m/s"]
    assert r.summary["one_foot_down_at_start"] == 1.0
    assert 45.0 <= r.summary["start_tilt_median_deg"] <= 52.0
    assert r.summary["roll_recovery"] < ROLL_RECOVERY_TARGET.low and r.summary["roll_recovery_low"] < ROLL_RECOVERY_TARGET.low
    assert r.summary["roll_recovery"] == 0.0
    assert r.paper and r.easier and "Wilson" in r.definitions


def test_roll_recovery_figure(tmp_path):
    r = roll_recovery(StandStill(), _cfg(), envs_per_case=1, gaits=("stand",), observe_s=0.5, **SHORT)
    assert ROLL_RECOVERY.plot(r, tmp_path).stat().st_size > 1000


# ------------------------------------------------------------------ pushes
def test_pushes_go_in_the_8_directions_of_the_heading_at_random_moments():
    r = disturbance.anti_disturbance(StandStill(), _cfg(), envs_per_case=2, push_speeds=(1.0,), gaits=("stand",), force_n=0.0,
                           roll_rates=(), observe_s=0.5, **SHORT)
    s = r.series
    assert list(s["directions"]) == list(disturbance.PUSH_DIRECTIONS) and (s["cell_tests"] == 2).all()
    angle = 2 * np.pi * s["direction"] / 8
    expected = np.stack([np.cos(angle), np.sin(angle)], 1)  # body frame: forward, left
    np.testing.assert_allclose(s["velocity_change_body_mps"], expected, atol=0.25)  # one control step after it
    t = s["disturbance_time_s"]
    assert ((t >= 0.5 - 1e-9) & (t < 0.7 - 1e-9)).all() and len(np.unique(t)) > 3  # own moments in the window
    share, low, high = s["cell_survived"], s["cell_low"], s["cell_high"]
    assert ((low <= share) & (share <= high)).all()


def test_a_stiff_robot_fails_the_trot_push_target():
    """Negative control of `trot_push_passed_upto_2mps` (target >= 0.9): with zero actions
    the robot does not trot, and pushes of 1.5-2 m/s topple it."""
    r = disturbance.anti_disturbance(StandStill(), _cfg(), envs_per_case=1, push_speeds=(0.5, 1.0, 1.5, 2.0), gaits=("trot",),
                           force_n=0.0, roll_rates=(), observe_s=2.0, **SHORT)
    s = r.summary
    assert s["trot_push_survival_upto_2mps"] < disturbance.TROT_PUSH_TARGET.low
    assert s["trot_push_passed_upto_2mps"] == 0.0  # it never trotted: no push is passed
    assert s["trot_push_survival_upto_2mps_low"] < s["trot_push_survival_upto_2mps"]
    assert abs(s["trot_speed_before_push_mps"]) < 0.1  # it stood: zero actions do not follow the command
    assert np.isnan(s["push_survival"])  # no standing robots in this batch
    assert [g["case"] for g in r.groups] == [f"push {v:g} m/s" for v in (0.5, 1.0, 1.5, 2.0)]
    assert r.groups[0]["trot_survived"] == 1.0 and r.groups[-1]["trot_survived"] < 0.5


def test_roll_impulses_topple_a_stiff_robot_only_when_they_pivot_on_the_feet():
    kwargs = dict(envs_per_case=1, push_speeds=(), gaits=("stand",), force_n=0.0, observe_s=1.5, **SHORT)
    feet = disturbance.anti_disturbance(StandStill(), _cfg(), **kwargs).summary
    trunk = disturbance.anti_disturbance(StandStill(), _cfg(), roll_pivot="trunk", **kwargs).summary
    assert feet["roll_impulse_survival"] == 0.0 and feet["roll_impulse_max_tilt_median_deg"] > 45.0
    assert trunk["roll_impulse_survival"] == 1.0 and trunk["roll_impulse_max_tilt_median_deg"] < 15.0


def test_the_disturbance_summary_keeps_the_bench_keys_and_adds_the_new_ones():
    r = disturbance.anti_disturbance(StandStill(), _cfg(), envs_per_case=1, push_speeds=(0.5, 2.5), force_s=0.2, observe_s=0.5,
                           **SHORT)
    new = {"trot_push_survival_upto_2mps", "trot_push_survival_upto_2mps_low", "run_push_survival_upto_2mps",
           "run_push_survival_upto_2mps_low", "trot_push_passed_upto_2mps", "trot_push_passed_upto_2mps_low",
           "run_push_passed_upto_2mps", "trotting_before_push", "trotting_after_push", "push_survival_left", "push_survival_right", "roll_impulse_survival",
           "roll_impulse_survival_low", "push_survival_above_2mps"}
    assert {"push_survival", "push_recovery_time_median_s", "force_survival"} | new <= set(r.summary)
    assert [g["case"] for g in r.groups] == ["push 0.5 m/s", "push 2.5 m/s", "force 40 N for 0.2 s"]
    assert r.series["cell_survived"].shape == (3, 2, 8)  # gait x size x direction


# ------------------------------------------------------------------ the drop
def test_the_tilted_drop_releases_the_lowest_foot_at_0_7_m():
    r = drop.drop_test(StandStill(), _cfg(), envs_per_case=2, lift_s=0.5, walk_s=0.5, observe_s=1.0, after_s=0.5,
                    settle_s=0.5)
    assert {"drop_feet_0.7m_survival", "drop_feet_0.7m_survival_low", "drop_feet_0.7m_walks_on",
            "drop_feet_height_survival", "drop_survival", "drop_walks_on"} <= set(r.summary)
    assert r.summary["drop_feet_0.7m_walks_on"] == 0.0  # negative control: zero actions do not walk on
    tilted, upright = r.groups[1], r.groups[0]
    assert 0.0 < tilted["release_tilt_deg_max"] <= np.degrees(np.arccos(np.cos(np.radians(10)) ** 2)) + 1e-6
    assert upright["release_tilt_deg_max"] == 0.0
    episode = r.episodes[1]  # the tilted case's first robot
    release = 25 + 25 + 25  # settle, walk, hold (control steps): the first sample after the release
    rot = quat_to_rotmat(episode.quat[release:release + 1])[0]
    feet_z = episode.position[release, 2] + episode.foot_pos[release] @ rot[2]
    assert feet_z.min() - a1.FOOT_RADIUS == pytest.approx(0.7, abs=0.01)  # 20 ms of falling later
    assert tilt_deg(body_frame_quantities(episode.qpos[release:release + 1], np.zeros((1, 18)))["gravity"])[0] > 0.5
