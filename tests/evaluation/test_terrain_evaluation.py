"""The terrain experiments (issue 20): out-of-sample maps, skill targets per terrain decided by
the Wilson lower bound, robots heading across ramps and steps with their crossings counted,
and the breaking-point ladders; a standing robot fails every terrain target."""

import hashlib
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from agile_cli.choices import EVALUATION_TERRAINS, TRAINING_TERRAINS
from agile_cli.env.config import EnvConfig

from agile_cli.env.terrain import EVALUATION_TERRAIN_SEEDS, PERIOD, TerrainParams, _step_blocks, make_ground
from agile_cli.evaluation.experiments import ladders as b
from agile_cli.evaluation.experiments import terrain as t
from agile_cli.evaluation.experiments.traversal import features_crossed
from agile_cli.evaluation.experiments.result import wilson_interval
from scripted_controllers import StandStill

SETTLE = dict(settle_s=0.5)
# Tiny sizes (the suite's TINY overrides in tests/evaluation/test_evaluation_suite.py work the same way).
TINY_TERRAINS = dict(envs_per_terrain=4, duration_s=1.0, accelerate_s=0.5, **SETTLE)
TINY_BREAKING = dict(robots_per_speed=2, step_rises=(0.05, 0.15), slope_angles=(15.0, 30.0), speeds=(1.0, 2.0),
                     terrain_seeds=(101,), duration_s=1.0, accelerate_s=0.5, **SETTLE)


@pytest.fixture(scope="module")
def terrains():
    return t.terrain_traversal(StandStill(), EnvConfig(threads=2), 0, **TINY_TERRAINS)


@pytest.fixture(scope="module")
def ladders():
    return b.breaking_points(StandStill(), EnvConfig(threads=2), 0, **TINY_BREAKING)


def _digest(ground) -> str:
    h = hashlib.sha256()
    for a in (ground.heights, ground.boxes, ground.tile_friction):
        if a is not None:
            h.update(np.round(np.asarray(a, float), 12).tobytes())
    h.update(repr((ground.kind, ground.friction, ground.half_x, ground.half_y, ground.with_plane, ground.solref,
                   ground.solimp)).encode())
    return h.hexdigest()[:16]


# ------------------------------------------------------------------ maps
def test_training_maps_are_unchanged():
    """The training terrains (and the graded ones) are bit-identical to before issue 20."""
    before = {("flat", 0): "a61b56749cce1b1b", ("slopes", 0): "92bacb6457493746", ("slopes", 1): "1dd3763a0a0934dc",
              ("steps", 0): "563183908ad76da8", ("steps", 1): "0d4838e4d2db4aa3", ("slopes:5", 0): "1c329e5f091830b9",
              ("steps:0.02", 0): "4bbda74d2404ceeb", ("rough", 0): "2200abf2680d23ec", ("tiles", 0): "a5d0c29f3a7c522b"}
    assert {key: _digest(make_ground(*key)) for key in before} == before


def test_evaluation_maps_are_out_of_sample():
    assert EnvConfig().terrain_seed not in EVALUATION_TERRAIN_SEEDS and len(set(EVALUATION_TERRAIN_SEEDS)) == 3
    for name in ("slopes", "steps", "rough", "tiles", "slopes20"):
        training = _digest(make_ground(name, EnvConfig().terrain_seed))
        digests = {_digest(make_ground(name, s)) for s in EVALUATION_TERRAIN_SEEDS}
        assert len(digests) == 3 and training not in digests, name


def _ramp_angles(ground) -> np.ndarray:
    """Inclination (deg) of each 0.5 m ramp of one period, in order along x."""
    h = np.asarray(ground.heights)[0]
    x = np.linspace(-ground.half_x, ground.half_x, len(h))
    ends = np.flatnonzero(np.isclose(np.mod(x + PERIOD / 2, 0.5), 0.0) | np.isclose(np.mod(x + PERIOD / 2, 0.5), 0.5))
    ends = ends[(x[ends] >= -PERIOD / 2 - 1e-9) & (x[ends] <= PERIOD / 2 + 1e-9)]
    return np.degrees(np.arctan(np.diff(h[ends]) / 0.5))


@pytest.mark.parametrize("seed", [0, 101])
def test_slopes20_is_its_own_draw_not_the_slopes_map_scaled(seed):
    steep, gentle = _ramp_angles(make_ground("slopes20", seed)), _ramp_angles(make_ground("slopes", seed))
    assert len(steep) == len(gentle) == 16
    assert np.abs(steep).max() <= 20.0 + 1e-9 and np.abs(steep).max() > 17.5 - 1e-9  # stratified: the top bin is hit
    # before issue 20 slopes20 was the slopes map of the same seed with every angle times 20/15
    assert not np.allclose(steep, gentle * 20 / 15, atol=0.5)


# ------------------------------------------------------------------ features crossed
def _walk(x: np.ndarray, y: float, alive: np.ndarray | None = None) -> SimpleNamespace:
    """A fake trace: one robot per column of x (T, N), at height 0.3, all at y."""
    position = np.stack([x, np.full_like(x, y), np.full_like(x, 0.3)], axis=-1)
    return SimpleNamespace(position=position, alive=np.ones(x.shape, bool) if alive is None else alive)


def test_ramp_joints_crossed():
    ground = make_ground("slopes", 101)
    steps = 601
    x = np.stack([np.linspace(-3.9, 8.1, steps),  # 12 m forward, past the period: joints every 0.5 m, 24
                  0.1 * np.sin(np.linspace(0, 20 * np.pi, steps)),  # back and forth over the joint at 0: once
                  np.linspace(0.25, -1.75, steps),  # 2 m backwards: joints at 0, -0.5, -1, -1.5
                  np.linspace(-3.9, 8.1, steps)], axis=1)  # falls halfway (at 2.1 m)
    alive = np.ones_like(x, dtype=bool)
    alive[301:, 3] = False
    crossed = features_crossed(_walk(x, 0.37, alive), 0, ground, "ramps")
    assert crossed.tolist() == [24, 1, 4, 12]


def test_step_edges_crossed_match_the_generator():
    """Walking one period along a row counts the edges of that row's blocks that rise 5 cm or more."""
    ground = make_ground("steps", 102)
    ex, ey, levels = _step_blocks(np.random.default_rng(102), TerrainParams().step_size, TerrainParams().step_height)
    y = 0.3  # on a surface sample row
    row = levels[np.searchsorted(ey, y + PERIOD / 2, side="right") - 1]
    expected = int(np.sum(np.abs(row - np.roll(row, 1)) >= 0.05 - 1e-9))  # edge before each block, the first wrapping
    assert expected > 2
    x = np.linspace(-PERIOD / 2 + 0.01, PERIOD / 2 + 0.01, 801)[:, None]
    assert features_crossed(_walk(x, y), 0, ground, "edges").tolist() == [expected]
    low = make_ground("steps:0.02", 102)  # 2 cm rises are below the counted 5 cm
    assert features_crossed(_walk(x, y), 0, low, "edges").tolist() == [0]


# ------------------------------------------------------------------ skill targets
def test_targets_are_decided_by_the_lower_bound():
    assert t.TRAINING_SKILL == t.SkillTarget(0.95, 0.9, 0.25) and t.UNSEEN_SKILL == t.SkillTarget(0.8, 0.8, 0.35)
    # 64 perfect robots cannot pass 0.95 by its lower bound; 128 pass with one fall, not with two
    assert wilson_interval(64, 64)[0] < 0.95
    assert wilson_interval(127, 128)[0] >= 0.95 > wilson_interval(126, 128)[0]
    assert t.TRAINING_TERRAIN_ROBOTS == 128 and t.TERRAIN_ROBOTS >= 64
    assert wilson_interval(58, t.TERRAIN_ROBOTS)[0] >= 0.8  # unseen: a few falls still pass
    # a lucky draw: 8 of 8 robots surviving is a share of 1.0, but its lower bound fails
    low = wilson_interval(8, 8)[0]
    assert not t.skill_met(t.UNSEEN_SKILL, low, 1.0, 0.1)
    assert t.skill_met(t.UNSEEN_SKILL, 0.85, 0.81, 0.3) and not t.skill_met(t.UNSEEN_SKILL, 0.85, 0.81, float("nan"))


def test_a_standing_robot_fails_every_terrain_target(terrains):
    r = terrains
    names = list(TRAINING_TERRAINS + EVALUATION_TERRAINS)
    assert [g["terrain"] for g in r.groups] == names
    for name in names:
        assert r.summary[f"{name}_skill_met"] is False, name
        assert r.summary[f"{name}_progress"] == 0.0 and r.summary[f"{name}_progress_low"] < 1e-9
        assert r.summary[f"{name}_survival"] == 1.0  # it stands: survival alone cannot tell
        assert r.summary[f"{name}_survival_low"] == pytest.approx(wilson_interval(4, 4)[0])
        assert abs(r.summary[f"{name}_tracking_error_mps"] - 1.0) < 0.1
        assert np.abs(r.series[f"{name}/distance_m"]).max() < 0.1
    assert r.summary["terrain_skills_met"] == 0 and r.summary["terrain_skills_tested"] == len(names)
    for key in ("slopes_survived", "steps_survived", "flat_survived", "survival_unseen_terrains",
                "slopes_tracking_error_mps", "tracking_error_unseen_mps", "flat_tracking_error_mps", "slippery_foot_slip_mps"):
        assert key in r.summary  # the v1 keys stay
    assert r.summary["survival_unseen_terrains"] == 1.0


def test_maps_headings_and_the_report_text(terrains):
    r = terrains
    rows = {g["terrain"]: g for g in r.groups}
    seeds = ", ".join(map(str, EVALUATION_TERRAIN_SEEDS))
    assert seeds in r.definitions and "terrain seed 0" in r.definitions and "out of sample" in r.definitions
    for name in ("slopes", "steps", "slopes20", "rough", "tiles"):
        assert rows[name]["maps"] == seeds and rows[name]["robots"] == 4
        np.testing.assert_array_equal(r.series[f"{name}/terrain_seed"], [101, 101, 102, 103])  # 4 robots over 3 maps
    for name in ("flat", "slippery", "soft"):
        assert rows[name]["maps"] == "plane"
    for name in ("slopes", "steps", "slopes20"):  # across the features: +x, -x, ...
        heading = r.series[f"{name}/heading_rad"]
        assert rows[name]["headings"] == "+x / -x"
        assert np.abs(np.angle(np.exp(1j * (heading - np.array([0, np.pi, 0, 0]))))).max() < 0.1
        crossed, moved = r.series[f"{name}/features_crossed"], np.abs(r.series[f"{name}/distance_m"])
        # standing still crosses nothing; on slopes20's 15-20 deg ramps a robot spawned at a ramp
        # joint settles a centimetre or two and may cross that one joint
        assert (moved < 0.05).all() and (crossed <= (1 if name == "slopes20" else 0)).all(), (name, crossed, moved)
    assert np.isnan(r.series["flat/features_crossed"]).all()
    assert len({e.label for e in r.episodes}) == len(r.episodes) == len(r.groups)
    assert {e.terrain_seed for e in r.episodes if e.terrain == "steps"} == {101}


def test_breaking_points_of_a_standing_robot(ladders):
    r = ladders
    assert r.name == "breaking_points"
    assert [(g["ladder"], g["level"], g["speed_mps"]) for g in r.groups] == [
        ("steps", 5.0, 1.0), ("steps", 5.0, 2.0), ("steps", 15.0, 1.0), ("steps", 15.0, 2.0),
        ("slopes", 15.0, 1.0), ("slopes", 15.0, 2.0), ("slopes", 30.0, 1.0), ("slopes", 30.0, 2.0)]
    for speed in ("1mps", "2mps"):
        # it stands, so it survives every rung (held to the top) but progresses on none
        assert np.isnan(r.summary[f"steps_breaking_rise_m_{speed}"])
        assert r.summary[f"steps_held_rise_m_{speed}"] == 0.15
        assert r.summary[f"steps_progress_breaking_rise_m_{speed}"] == 0.05
        assert np.isnan(r.summary[f"slopes_breaking_angle_deg_{speed}"])
        assert r.summary[f"slopes_progress_breaking_angle_deg_{speed}"] == 15.0
    assert all(g["robots"] == 2 and g["maps"] == "101" and g["progress"] == 0.0 for g in r.groups)
    assert "101" in r.definitions and "below 0.5" in r.definitions
    assert [e.label for e in r.episodes] == ["breaking_points/steps", "breaking_points/slopes"]
    assert r.series["steps_survival"].shape == (2, 2)


def test_breaking_point_is_the_lowest_rung_below_half(monkeypatch):
    """A fake ladder: survival 1.0, 0.4, 0.6 at 1 m/s breaks at the second rung (held: the first)."""
    shares = iter([1.0, 0.4, 0.6])

    def fake_traverse(controller, env_cfg, seed, terrain, terrain_seed, command, yaw, *, duration_s, settle_s):
        return SimpleNamespace(episode=lambda env, label: label), 1, None

    def fake_per_robot(trace, settle, accelerate_s, ground, features):
        survived = np.zeros(10, bool)
        survived[:int(round(10 * next(shares)))] = True
        return {"speed_mps": np.ones(10), "survived": survived, "progressed": survived, "error_xy": np.zeros(10),
                "features_crossed": np.zeros(10), "terrain_seed": np.full(10, 101)}

    monkeypatch.setattr(b, "traverse", fake_traverse)
    monkeypatch.setattr(b, "per_robot", fake_per_robot)
    r = b.breaking_points(None, EnvConfig(), robots_per_speed=10, step_rises=(0.05, 0.1, 0.15), slope_angles=(),
                          speeds=(1.0,), terrain_seeds=(101,))
    assert r.summary["steps_breaking_rise_m_1mps"] == 0.1 and r.summary["steps_held_rise_m_1mps"] == 0.05
    assert [g["breaking_point"] for g in r.groups] == [False, True, False]
    assert [g["broken"] for g in r.groups] == [False, True, False]


def test_figures_draw(terrains, ladders, tmp_path, monkeypatch):
    figures = {}
    real_save = t.save_figure

    def keep(fig, out_dir, name):
        figures[name] = fig
        return real_save(fig, out_dir, name)

    for module in (t, b):
        monkeypatch.setattr(sys.modules[module.__name__], "save_figure", keep)
    for r, plot in ((terrains, t.plot_terrains), (ladders, b.plot_breaking_points)):
        path = plot(r, tmp_path)
        assert path == tmp_path / f"{r.name}.png" and path.stat().st_size > 1000
        assert all(ax.has_data() for ax in figures[r.name].axes), r.name
    assert len(figures["breaking_points"].axes) == 2
