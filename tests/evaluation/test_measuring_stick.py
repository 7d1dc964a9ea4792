"""The targets measure what their names say (issue 31): scripted controllers that pass the old
gates must fail the new ones.

A scripted controller here is the real rollout of a standing robot whose recorded trace is then
rewritten (`scripted`): perfect tracking that ends in a fall, perfect xy tracking that ignores
yaw, and so on. Every other recorded quantity stays the simulator's. Each test names the
loophole it closes; on the code before issue 31 (4547e7c) each of them fails."""

import numpy as np
import pytest

from agile_cli.env.config import EnvConfig
from agile_cli.env.observation import ACTION_SIZE
from agile_cli.env.terrain import EVALUATION_TERRAIN_SEEDS, make_ground
from agile_cli.evaluation import experiments as ex
from agile_cli.evaluation.experiments import disturbance, protocol, recovery, roll, speed, terrain, tracking, traversal
from scripted_controllers import StandStill

SETTLE = dict(settle_s=0.5)


@pytest.fixture(scope="module")
def cfg():
    return EnvConfig(threads=2)


def scripted(monkeypatch, module, edit) -> None:
    """`module`'s rollouts record what `edit(trace)` makes of the real trace."""
    real = module.Rollout

    class Scripted(real):
        def trace(self):
            trace = super().trace()
            edit(trace)
            return trace

    monkeypatch.setattr(module, "Rollout", Scripted)


def track_xy(trace) -> None:
    trace.lin_vel[..., :2] = trace.command[..., :2]


def track_all(trace) -> None:
    track_xy(trace)
    trace.ang_vel[..., 2] = trace.command[..., 2]


def fall_from(share: float):
    """An edit: every robot falls `share` of the way through the rollout."""
    def edit(trace) -> None:
        trace.alive[int(share * trace.steps):] = False
    return edit


def chain(*edits):
    def edit(trace) -> None:
        for e in edits:
            e(trace)
    return edit


# ------------------------------------------------------------------ item 1: a sprint that ends in a fall
LINEAR = dict(envs=2, speeds=(1.0, 2.0, 3.0), stage_s=0.5, window_s=0.5, **SETTLE)


def test_a_sprint_that_ends_in_a_fall_has_no_top_speed(cfg, monkeypatch):
    """Tracks every stage exactly, then falls in the last one: the best window before the fall
    used to be its top speed (~3 m/s) and the ramp's falls were read by no target."""
    scripted(monkeypatch, speed, chain(track_xy, fall_from(0.9)))
    s = speed.linear_speed_tracking(StandStill(), cfg, **LINEAR).summary
    assert s["top_speed_median_best_0.5s_mps"] == 0.0 and s["top_speed_max_best_0.5s_mps"] == 0.0
    assert s["highest_tracked_command_median_mps"] == 0.0 and s["fastest_measured_speed_median_mps"] == 0.0
    assert s["fallen"] == 1.0 > speed.LINEAR_FALL_TARGET.high


def test_the_same_sprint_without_the_fall_keeps_its_top_speed(cfg, monkeypatch):
    """Positive control of the test above: the script itself is a fast, clean run."""
    scripted(monkeypatch, speed, track_xy)
    s = speed.linear_speed_tracking(StandStill(), cfg, **LINEAR).summary
    assert s["fallen"] == 0.0
    assert s["top_speed_median_best_0.5s_mps"] == pytest.approx(3.0)
    assert s["fastest_measured_speed_median_mps"] == pytest.approx(3.0)
    assert s["highest_tracked_command_median_mps"] == 3.0


def test_the_top_speed_targets_read_the_median_robot_and_the_ramps_falls():
    from agile_cli.evaluation.targets import TARGETS
    keys = {(t.experiment, t.key): t for t in TARGETS if t.variant is None}
    assert ("linear_speed", "fastest_measured_speed_mps") not in keys  # the best of 32 robots: gone
    assert keys[("linear_speed", "fastest_measured_speed_median_mps")].low == 4.7
    assert keys[("linear_speed", "fallen")] == speed.LINEAR_FALL_TARGET


# ------------------------------------------------------------------ item 9: turns, grid yaw, errors of fallen robots
def test_a_full_turn_that_ends_in_a_fall_is_not_completed():
    dt, steps = 0.02, 501
    time = np.arange(steps) * dt
    yaw = np.angle(np.exp(1j * 2.0 * time))[:, None]  # a full turn at 2 rad/s by 3.14 s ...
    alive = np.ones_like(yaw, dtype=bool)
    alive[250:] = False  # ... and a fall at 5 s
    turns = ex.analyse_turns(yaw, alive, np.full(1, 2.0), dt)
    assert not turns["completed"][0] and np.isnan(turns["turn_time_s"][0])


def test_a_robot_that_ignores_yaw_fails_the_grid(cfg, monkeypatch):
    """Perfect xy tracking, no turning: the grid gated xy only and passed it."""
    scripted(monkeypatch, protocol, track_xy)  # the grid's and omnidirectional rollouts run there
    s = tracking.command_grid(StandStill(), cfg, points=2, envs_per_cell=1, walk_s=0.5, hold_s=1.0, accelerate_s=0.5,
                           **SETTLE).summary
    assert s["grid_worst_fall_rate"] == 0.0 and s["grid_worst_tracking_error_mps"] < 0.05
    assert s["grid_worst_wz_error_radps"] == pytest.approx(3.14, abs=0.01)  # far above GRID_WZ_ERROR_TARGET
    assert s["grid_targets_met"] is False


def test_omnidirectional_error_counts_a_fallen_robot_as_standing_still(cfg, monkeypatch):
    """Tracks exactly, then falls halfway through the measured window: its error used to be its
    samples before the fall only (0)."""
    duration, accelerate = 2.0, 0.5
    settle_steps, measured = 25, 75  # 0.5 s settling; 1.5 s measured at 50 Hz
    scripted(monkeypatch, protocol, chain(track_all, lambda t: t.alive.__setitem__(
        slice(settle_steps + 25 + measured // 3, None), False)))
    r = tracking.omnidirectional_tracking(StandStill(), cfg, envs=4, duration_s=duration, accelerate_s=accelerate,
                                       **SETTLE)
    command = r.series["command"]
    assert r.summary["fall_rate"] == 1.0
    # two thirds of the window standing still: 2/3 of |c| (and of |c_wz|)
    np.testing.assert_allclose(r.summary["xy_error_mps"], np.linalg.norm(command[:, :2], axis=1).mean() * 2 / 3,
                               rtol=0.05)
    np.testing.assert_allclose(r.summary["wz_error_radps"], np.abs(command[:, 2]).mean() * 2 / 3, rtol=0.05)


def test_terrain_error_counts_a_fallen_robot_as_standing_still(cfg, monkeypatch):
    scripted(monkeypatch, traversal, chain(track_xy, fall_from(0.6)))
    r = terrain.terrain_traversal(StandStill(), cfg, envs_per_terrain=2, terrains=("flat",), speed=1.0,
                                  duration_s=2.0, accelerate_s=0.5, **SETTLE)
    row = r.groups[0]
    assert row["survived"] == 0.0
    assert row["tracking_error_mps"] > 0.3  # ~ the share of the window after the fall x 1 m/s


# ------------------------------------------------------------------ item 3: pushes and rolls at a gait check the gait
def test_a_robot_that_stands_when_told_to_trot_passes_no_push(cfg):
    """It stands through pushes of 0.5-1 m/s and used to score them as trotting pushes survived."""
    r = disturbance.anti_disturbance(StandStill(), cfg, envs_per_case=1, push_speeds=(0.5, 1.0), gaits=("trot",), force_n=0.0,
                           roll_rates=(), observe_s=2.0, **SETTLE)
    s = r.summary
    from agile_cli.evaluation.targets import targets_of
    target = next(t for t in targets_of("skills") if t.experiment == "disturbance" and t.key.startswith("trot_push"))
    assert not target.met(s[target.key]), target  # the pipeline's target reads the gated share
    assert s["trot_push_survival_upto_2mps"] > 0.5  # it survives most of them ...
    assert s["trot_push_passed_upto_2mps"] == 0.0 < disturbance.TROT_PUSH_TARGET.low  # ... but was never trotting
    assert s["trotting_before_push"] == 0.0 and s["trotting_after_push"] == 0.0


def test_at_gait_and_resumed():
    assert recovery.at_gait(np.array([1.5, 1.2, 0.0, np.nan]), np.full(4, 1.5)).tolist() == [True, True, False, False]


def upright_and_standing(trace) -> None:
    """Back upright at once and never falls, but does not move: stands when told to trot."""
    trace.gravity[...] = (0.0, 0.0, -1.0)
    trace.alive[:] = True
    trace.lin_vel[...] = 0.0
    trace.velocity[...] = 0.0


def test_a_robot_that_stands_when_told_to_trot_does_not_recover_from_a_roll_at_the_trot(cfg, monkeypatch):
    """Upright and alive used to be a recovery; at the trot it must trot again at the end."""
    scripted(monkeypatch, roll, upright_and_standing)
    r = roll.roll_recovery(StandStill(), cfg, envs_per_case=2, gaits=("stand", "trot"), observe_s=2.0, **SETTLE)
    assert r.summary["roll_recovery_trot"] == 0.0  # not trotting at the end
    assert r.summary["roll_recovery_stand"] == 1.0  # standing was what it was asked: recovered
    assert [g["resumed"] for g in r.groups] == [1.0, 0.0]


def test_roll_recovery_needs_the_robot_to_stay_upright(cfg, monkeypatch):
    """One sample below 10 deg within 1.5 s used to count as recovered; a robot that touches
    upright and tips back to 30 deg at once must not."""
    def bounce(trace) -> None:
        tilt = np.radians(np.where(np.arange(trace.steps) % 10 == 0, 5.0, 30.0))[:, None]
        trace.gravity[..., 0] = np.sin(tilt)
        trace.gravity[..., 1] = 0.0
        trace.gravity[..., 2] = -np.cos(tilt)
        trace.alive[:] = True  # and it never falls
    scripted(monkeypatch, roll, bounce)
    r = roll.roll_recovery(StandStill(), cfg, envs_per_case=2, gaits=("stand",), observe_s=2.0, **SETTLE)
    assert r.summary["roll_recovery"] == 0.0 and r.groups[0]["upright_in_time"] == 0.0


# ------------------------------------------------------------------ items 4, 5, 8: unseen by the run, slopes20, provenance
def test_a_terrain_the_run_trained_on_is_judged_on_the_training_bar(cfg):
    kwargs = dict(envs_per_terrain=2, terrains=("flat", "slippery"), speed=0.5, duration_s=1.0, accelerate_s=0.5,
                  **SETTLE)
    plain = terrain.terrain_traversal(StandStill(), cfg, **kwargs)
    trained = terrain.terrain_traversal(StandStill(), cfg, trained_on=("flat", "slippery"), **kwargs)
    assert {row["terrain"]: row["seen_in_training"] for row in plain.groups} == {"flat": True, "slippery": False}
    assert {row["terrain"]: row["seen_in_training"] for row in trained.groups} == {"flat": True, "slippery": True}
    assert plain.summary["unseen_terrains"] == ["slippery"] and trained.summary["unseen_terrains"] == []
    assert terrain.skill_target("slippery", ("flat",)) == terrain.UNSEEN_SKILL
    assert terrain.skill_target("slippery", ("flat", "slippery")) == terrain.TRAINING_SKILL
    assert terrain.skill_target("steps", ("flat", "steps:0.03")) == terrain.TRAINING_SKILL


def test_the_run_controller_knows_what_its_policy_trained_on(tmp_path):
    from agile_cli.rl.config import TrainConfig
    from agile_cli.run.controller import RunController
    stub = RunController.__new__(RunController)  # what it serves decides, not the weights
    stub.cfg = TrainConfig(env=EnvConfig(terrain="slippery"))
    assert stub.cfg.curriculum.stage_terrains == ("slopes", "steps")
    stub.policy_source = tmp_path / "checkpoints" / "final.pt"
    assert stub.trained_on == ("slippery",)
    stub.policy_source = tmp_path / "curriculum" / "final.pt"
    assert stub.trained_on == ("slippery", "slopes", "steps")


def test_every_slopes20_ramp_is_steeper_than_training_allows():
    for seed in (0, *EVALUATION_TERRAIN_SEEDS):
        angles = np.degrees(np.abs(make_ground("slopes20", seed).boxes[:, 6]))
        assert (angles >= 15.0 - 1e-9).all() and (angles <= 20.0 + 1e-9).all(), (seed, np.sort(angles))
        assert angles.max() - angles.min() > 3.0  # spread over the band, not one angle


def test_metrics_say_which_maps_each_terrain_was_evaluated_on(cfg):
    r = terrain.terrain_traversal(StandStill(), cfg, envs_per_terrain=3, terrains=("flat", "steps"), speed=0.5,
                                  duration_s=0.5, accelerate_s=0.25, **SETTLE)
    rows = {row["terrain"]: row for row in r.groups}
    assert rows["flat"]["map_seeds"] == [] and rows["steps"]["map_seeds"] == list(EVALUATION_TERRAIN_SEEDS)
    assert rows["steps"]["in_sample_maps"] == []  # the training map (seed 0) is not among them
    assert r.summary["training_terrain_seed"] == cfg.terrain_seed == 0
    assert r.summary["evaluation_terrain_seeds"] == list(EVALUATION_TERRAIN_SEEDS)
    assert r.summary["trained_on"] == list(terrain.TRAINING_TERRAINS)
