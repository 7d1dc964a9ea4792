"""Speed experiments without loopholes (issue 20, items 5 and 6): the top speed as a median of
each robot's best 1 s, the yaw groups up to 3.14 rad/s with nobody dropping out, and the
command grid's worst cell. Negative controls: a zero-action robot fails every target."""

import inspect

import numpy as np
import pytest

from agile_cli.env.config import EnvConfig
from agile_cli.env.observation import ACTION_SIZE, OBS_LAYOUT
from agile_cli.evaluation import experiments as ex
from agile_cli.evaluation.experiments import speed, tracking, turning
from agile_cli.robot.layout import joint_index
from scripted_controllers import StandStill

SETTLE = dict(settle_s=0.5)
TINY_LINEAR = dict(envs=2, speeds=(1.0, 2.0), stage_s=0.5, **SETTLE)  # as TINY in test_evaluation_suite.py
TINY_YAW = dict(envs_per_rate=1, rates=(-3.14, -1.0, 1.0, 3.14), max_turn_s=1.0, **SETTLE)
TINY_GRID = dict(points=2, envs_per_cell=1, walk_s=0.5, hold_s=1.0, accelerate_s=0.5, **SETTLE)
COMMAND = OBS_LAYOUT.slice("command")


class FallWhenTurningLeft(StandStill):
    """Stands, but folds its left legs (and topples within ~0.2 s) while commanded wz > 0.5 rad/s."""

    FOLD = np.zeros(ACTION_SIZE)
    for leg in ("FL", "RL"):
        FOLD[joint_index(leg, "thigh")], FOLD[joint_index(leg, "calf")] = 6.0, -6.0

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.where(obs[:, COMMAND][:, 2:3] > 0.5, self.FOLD, 0.0)


@pytest.fixture(scope="module")
def cfg():
    return EnvConfig(threads=2)


# ------------------------------------------------------------------ top speed
def test_best_window_speed_counts_only_clean_windows_and_every_robot():
    vx = np.zeros((10, 4))
    vx[2:6, 0] = 5.0  # robot 0: 5 m/s for 4 samples, clean throughout
    vx[2:6, 1] = 5.0  # robot 1: the same, but it falls at sample 4: only windows ending before count
    vx[:, 2] = 3.0  # robot 2: 3 m/s, a leg collision at sample 0: no clean window at all
    vx[:, 3] = np.arange(10)  # robot 3: accelerating
    clean = np.ones((10, 4), dtype=bool)
    clean[4:, 1] = False
    clean[0, 2] = False
    best = speed.best_window_speed(vx, clean, window=4)
    np.testing.assert_allclose(best, [5.0, 2.5, 0.0, 7.5])  # robot 1: samples 0-3; robot 2 counts as 0
    with pytest.raises(ValueError, match="must fit the ramp"):
        speed.best_window_speed(vx, clean, window=11)


def test_a_standing_robot_has_no_top_speed_and_the_v1_keys_stay(cfg):
    r = speed.linear_speed_tracking(StandStill(), cfg, **TINY_LINEAR)
    s = r.summary
    assert s["top_speed_median_best_1s_mps"] < 0.1 and s["top_speed_max_best_1s_mps"] < 0.1  # target >= 4.7: fails
    assert s["top_speed_robots"] == 2 and r.series["best_window_mps"].shape == (2,)
    for key in ("fastest_measured_speed_median_mps", "fastest_measured_speed_max_mps", "highest_tracked_command_median_mps",
                "knee_contact_step_share_up_to_2_mps", "fallen"):
        assert key in s  # read by the paper set's targets (evaluation/targets.py)
    assert s["highest_tracked_command_median_mps"] == 0.0
    assert inspect.signature(speed.linear_speed_tracking).parameters["envs"].default >= 32
    with pytest.raises(ValueError, match="must fit the ramp"):
        speed.linear_speed_tracking(StandStill(), cfg, **{**TINY_LINEAR, "window_s": 2.0})


# ------------------------------------------------------------------ yaw
def test_yaw_groups_reach_the_training_range_in_both_directions():
    assert turning.YAW_RATES == (-3.14, -2.5, -2.0, -1.5, -1.0, -0.5, 0.5, 1.0, 1.5, 2.0, 2.5, 3.14)
    assert inspect.signature(turning.angular_speed_tracking).parameters["envs_per_rate"].default >= 10


def test_every_robot_gets_a_turn_rate_none_drops_out():
    dt, steps = 0.02, 501  # 10 s
    time = np.arange(steps) * dt
    # commanded 2 rad/s left: completes at 2 rad/s; stalls at 0.5 rad/s; turns right; falls after 2 s at 2 rad/s
    yaw = np.angle(np.exp(1j * np.stack([2.0 * time, 0.5 * time, -1.0 * time, 2.0 * time], 1)))
    alive = np.ones_like(yaw, dtype=bool)
    alive[100:, 3] = False
    turns = ex.analyse_turns(yaw, alive, np.full(4, 2.0), dt)
    assert turns["completed"].tolist() == [True, False, False, False]
    # 2*pi/t; 5 rad in 10 s; 0 (against the command); 4 rad before the fall, over the 10 s allowed
    np.testing.assert_allclose(turns["achieved_rate_radps"], [2.0, 0.5, 0.0, 0.4], atol=0.02)


def test_a_standing_robot_completes_no_turn_and_does_not_drop_out(cfg):
    r = turning.angular_speed_tracking(StandStill(), cfg, **TINY_YAW)
    s = r.summary
    assert [(g["command_radps"], g["turn"]) for g in r.groups] == [(-3.14, "right"), (-1.0, "right"), (1.0, "left"),
                                                                  (3.14, "left")]
    assert s["yaw_completed_share_min"] == 0.0  # target >= 0.9: fails
    # it stalls: its ratio is measured (near 0), not dropped (target 0.8-1.2: fails)
    assert 0.0 <= s["yaw_ratio_median_left"] < 0.1 and 0.0 <= s["yaw_ratio_median_right"] < 0.1
    assert s["yaw_ratio_group_median_max"] < 0.1
    assert s["yaw_groups_met"] == 0 and s["yaw_groups"] == 4 and not any(g["met"] for g in r.groups)
    assert np.isnan(s["ratio_to_command_median"])  # the paper set: completed turns up to 2 rad/s only
    assert s["completed"] == 0.0 and s["fallen"] == 0.0 and s["yaw_fallen"] == 0.0


def test_a_robot_that_falls_counts_as_not_completed(cfg):
    r = turning.angular_speed_tracking(FallWhenTurningLeft(), cfg, **TINY_YAW)
    left = [g for g in r.groups if g["turn"] == "left"]
    right = [g for g in r.groups if g["turn"] == "right"]
    assert all(g["fallen"] == 1.0 and g["completed"] == 0.0 and g["ratio_all_robots"] < 0.1 for g in left)
    assert all(g["fallen"] == 0.0 for g in right)
    assert r.summary["yaw_fallen"] == 0.5 and r.summary["yaw_completed_share_min"] == 0.0
    assert r.summary["yaw_worst_group_radps"] in (-3.14, -1.0, 1.0, 3.14)
    assert np.isfinite(r.series["achieved_rate_radps"]).all()  # every robot has a rate


# ------------------------------------------------------------------ command grid
def test_the_quick_check_says_a_standing_robot_runs_slow_by_the_whole_command(cfg):
    """The flat check's signed error (mean vx - command): a robot that stands is short by the
    command at each speed, so its |vx err| and its bias agree in size and the bias is negative."""
    from agile_cli.evaluation.quick import quick_evaluate

    out = quick_evaluate(StandStill(), cfg, speeds=(0.5, 1.5), envs_per_command=2, duration_s=1.0, settle_s=0.5)
    for speed, r in out.items():
        assert r["fall_rate"] == 0.0
        assert r["vx_bias"] == pytest.approx(-float(speed), abs=0.05) and r["abs_vx_err"] == pytest.approx(-r["vx_bias"], abs=0.02)


def test_grid_default_size_resolves_its_cells():
    params = inspect.signature(tracking.command_grid).parameters
    cells = params["points"].default ** 3
    assert cells == 125 and params["envs_per_cell"].default * cells * len(params["starts"].default) == 2000
    assert tracking.COMMAND_GRID.name == "command_grid"


def test_a_standing_robot_fails_the_grid_on_tracking(cfg):
    r = tracking.command_grid(StandStill(), cfg, **TINY_GRID)
    s = r.summary
    assert len(r.groups) == 2 * 8 and {g["start"] for g in r.groups} == {"rest", "walking"}
    assert {(g["vx_mps"], g["vy_mps"], g["wz_radps"]) for g in r.groups} == {
        (vx, vy, wz) for vx in (-2.0, 2.0) for vy in (-2.0, 2.0) for wz in (-3.14, 3.14)}
    assert s["grid_worst_fall_rate"] == 0.0 and s["grid_cells_over_5pct_falls"] == 0 and s["grid_cells"] == 16
    # it stands: every cell's error is the commanded speed itself, far above 0.5 m/s
    np.testing.assert_allclose([g["xy_error_mps"] for g in r.groups], np.hypot(2.0, 2.0), atol=0.1)
    assert s["grid_worst_tracking_error_mps"] > tracking.GRID_ERROR_TARGET.high and s["grid_targets_met"] is False
    assert s["grid_fall_rate_upper95"] > 0.0 and all(g["fall_rate_upper95"] > 0.5 for g in r.groups)  # 0 of 1


def test_grid_finds_the_cell_where_robots_fall(cfg):
    r = tracking.command_grid(FallWhenTurningLeft(), cfg, **TINY_GRID)
    s = r.summary
    for g in r.groups:  # falls exactly where commanded to turn left: after the switch, from either start
        assert g["fall_rate"] == (1.0 if g["wz_radps"] > 0 else 0.0), g
    assert s["grid_worst_fall_rate"] == 1.0 and "wz +3.14" in s["grid_worst_cell"]
    assert s["grid_cells_over_5pct_falls"] == 8 and s["grid_fall_rate"] == 0.5 and s["grid_targets_met"] is False
    assert s["grid_worst_fall_rate_rest"] == s["grid_worst_fall_rate_walking"] == 1.0
    episode = r.episodes[0]
    assert episode.label == "command_grid/worst_cell" and episode.command[-1, 2] == pytest.approx(3.14)


def test_grid_walking_start_walks_before_the_switch(cfg):
    r = tracking.command_grid(StandStill(), cfg, **{**TINY_GRID, "starts": ("walking",)})
    episode = r.episodes[0]
    settle, walk = 25, 25  # 0.5 s each at 50 Hz
    assert (episode.command[:settle] == 0.0).all()
    np.testing.assert_allclose(episode.command[settle:settle + walk], [[1.0, 0.0, 0.0]] * walk)
    assert (episode.command[settle + walk:] != 0.0).all()
    with pytest.raises(ValueError, match="unknown grid start"):
        tracking.command_grid(StandStill(), cfg, **{**TINY_GRID, "starts": ("running",)})


def test_grid_figure(cfg, tmp_path):
    r = tracking.command_grid(StandStill(), cfg, **TINY_GRID)
    path = tracking.COMMAND_GRID.plot(r, tmp_path)
    assert path.name == "command_grid.png" and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_figures_of_the_speed_experiments(cfg, tmp_path):
    linear = speed.linear_speed_tracking(StandStill(), cfg, **TINY_LINEAR)
    yaw = turning.angular_speed_tracking(FallWhenTurningLeft(), cfg, **TINY_YAW)
    for experiment, r in ((speed.LINEAR_SPEED, linear), (turning.ANGULAR_SPEED, yaw)):
        assert experiment.plot(r, tmp_path).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ------------------------------------------------------------------ the peer bench compares the learners on the grid
class ZeroActor:
    def act(self, obs):
        import torch

        return torch.zeros(obs.shape[0], ACTION_SIZE)


def test_the_peer_bench_evaluates_each_learner_on_the_grid(monkeypatch):
    from agile_cli.bench import peer_bench
    from agile_cli.rl.config import resolve_config

    assert peer_bench.PEER_GRID["envs_per_cell"] < tracking.GRID_ROBOTS_PER_CELL  # smaller than the suite's, same grid
    monkeypatch.setattr(peer_bench, "PEER_GRID", TINY_GRID)
    monkeypatch.setattr(peer_bench, "quick_evaluate", lambda controller, env_cfg: {})
    monkeypatch.setattr(peer_bench, "omnidirectional_tracking", lambda *a: type("R", (), {"summary": {}})())
    cfg = resolve_config("smoke", overrides=["env.threads=2"], seed=0)
    out = peer_bench.evaluate_learner(ZeroActor(), cfg)
    grid = out["command_grid"]
    assert grid["grid_cells"] == 16 and grid["grid_worst_fall_rate"] == 0.0 and grid["grid_targets_met"] is False


def test_the_peer_table_shows_the_grid_worst_fall_rate(monkeypatch):
    from typer.testing import CliRunner

    from agile_cli.bench import peer_bench
    from agile_cli.cli.main import app

    row = {"iterations": 3, "quick": {k: {"abs_vx_err": 0.1, "fall_rate": 0.0} for k in ("0.5", "1.0", "1.5")},
           "omnidirectional": {"xy_error_mps": 0.2, "fall_rate": 0.0}, "command_grid": {"grid_worst_fall_rate": 0.375}}
    canned = {"runs": [{"seed": 0, "agile": row}], "differences": [], "omnidirectional_error_mean_mps": {"agile": 0.2},
              "omnidirectional_error_ratio_of_means": None, "omnidirectional_error_ratio_per_seed": [None]}
    monkeypatch.setattr(peer_bench, "bench_peer_seeds", lambda *a, **k: canned)
    from agile_cli.cli.console import console

    monkeypatch.setattr(console, "width", 240)  # the table fits whatever terminal the suite runs in (COLUMNS=40)
    result = CliRunner().invoke(app, ["bench", "peer", "--learner", "agile"], env={"COLUMNS": "240"})
    assert result.exit_code == 0, result.output
    assert "grid worst falls" in result.output and "38%" in result.output
