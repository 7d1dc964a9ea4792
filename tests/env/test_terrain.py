"""Training terrains match the paper's words (Fig. 5C): slopes spread over 0-15 deg, 5 cm steps."""

import numpy as np
import pytest

from agile_cli.env.terrain import PERIOD, TerrainParams, make_ground


def _axis(ground) -> np.ndarray:
    return np.linspace(-ground.half_x, ground.half_x, np.asarray(ground.heights).shape[1])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_slope_inclinations_spread_evenly_over_0_to_15_degrees(seed):
    g = make_ground("slopes", seed)
    h = np.asarray(g.heights)
    x = _axis(g)
    assert np.allclose(h, h[:1])  # ramps across x: every row has the same profile
    angles = np.degrees(np.arctan(np.abs(np.diff(h[0]) / np.diff(x))))  # inclination of each grid cell
    inside = (x[:-1] >= -PERIOD / 2) & (x[:-1] < PERIOD / 2)  # one period
    angles = angles[inside]
    assert angles.max() <= 15.0 + 1e-9
    # uniform on [0, 15] (stratified): mean about 7.5, and each quarter of the range holds
    # exactly a quarter of the ground
    assert abs(angles.mean() - 7.5) < 1.0
    quarters = np.histogram(angles, bins=[0, 3.75, 7.5, 11.25, 15])[0] / len(angles)
    np.testing.assert_allclose(quarters, 0.25)


def test_slopes_are_periodic_and_the_maximum_is_a_parameter():
    g = make_ground("slopes", 0)
    h, x = np.asarray(g.heights)[0], _axis(make_ground("slopes", 0))
    period = int(round(PERIOD / (x[1] - x[0])))
    np.testing.assert_allclose(h[period:], h[:-period], atol=1e-12)
    steep = np.asarray(make_ground("slopes20", 0).heights)[0]
    assert np.degrees(np.arctan(np.abs(np.diff(steep)).max() / (x[1] - x[0]))) > 17.0


@pytest.mark.parametrize("seed", [0, 1])
def test_every_step_edge_rises_5_cm_or_is_level(seed):
    h = np.asarray(make_ground("steps", seed).heights)
    rises = np.concatenate([np.abs(np.diff(h, axis=0)).ravel(), np.abs(np.diff(h, axis=1)).ravel()])
    edges = rises[rises > 1e-9]
    np.testing.assert_allclose(edges, TerrainParams().step_height)
    # blocks are 0.4-1 m, so an edge every ~14 cells per row; about half of them are steps
    assert len(edges) > 0.5 * (2 * h.shape[0] * h.shape[1]) / 14 / 2


def test_graded_training_terrains():
    from agile_cli.env.config import EnvConfig
    from agile_cli.env.terrain import parse_terrain

    gentle = np.asarray(make_ground("slopes:5", 0).heights)[0]
    x = _axis(make_ground("slopes:5", 0))
    assert np.degrees(np.arctan(np.abs(np.diff(gentle)).max() / (x[1] - x[0]))) <= 5.0 + 1e-9
    low = np.asarray(make_ground("steps:0.02", 0).heights)
    rises = np.abs(np.diff(low, axis=1))
    np.testing.assert_allclose(rises[rises > 1e-9], 0.02)
    assert parse_terrain("slopes") == ("slopes", None) and parse_terrain("steps:0.03") == ("steps", 0.03)
    for bad, why in [("flat:3", "takes no difficulty"), ("slopes:x", "not a number"), ("slopes:-1", "positive"),
                     ("moon", "unknown terrain")]:
        with pytest.raises(ValueError, match=why):
            parse_terrain(bad)
    assert EnvConfig(terrain="slopes:7.5").terrain == "slopes:7.5"


def test_uneven_terrains_are_boxes_that_hold_a_foot_up():
    """The training terrains and the rough one are boxes, not a height field: MuJoCo's
    height-field collider lets the A1's 2 cm feet sink in (mujoco#2883). A foot-sized sphere
    dropped on a step block, a ramp or a stone comes to rest on its surface, not inside it."""
    import mujoco

    from agile_cli.env.terrain import ground_height
    from agile_cli.robot.a1 import ground_xml

    for name in ("steps", "slopes", "rough"):
        ground = make_ground(name, 0)
        assert ground.kind == "boxes" and len(ground.boxes) > 0
        geoms = ground_xml(ground)
        x, y = 0.31, -0.42
        top = float(ground_height(ground, np.array([x]), np.array([y]))[0])
        xml = (f'<mujoco><option timestep="0.005"/><default><default class="ground">'
               f'<geom contype="0" conaffinity="1"/></default></default><worldbody>{geoms}'
               f'<body pos="{x} {y} {top + 0.1}"><freejoint/><geom type="sphere" size="0.02" mass="0.5"/></body>'
               '</worldbody></mujoco>')
        model = mujoco.MjModel.from_xml_string(xml)
        data = mujoco.MjData(model)
        for _ in range(400):
            mujoco.mj_step(model, data)
        # resting on the surface (a ramp lets it roll a little, so compare with the height below it)
        below = float(ground_height(ground, np.array([data.qpos[0]]), np.array([data.qpos[1]]))[0])
        assert abs(data.qpos[2] - (below + 0.02)) < 0.01, (name, data.qpos[:3], below)


def test_rough_terrain_is_a_periodic_grid_of_stones():
    """10 cm stones tile the whole field without gaps; tops within +-amplitude, repeating
    with the period in x and y, and the spawn-height samples at a stone's centre read it."""
    from agile_cli.env.terrain import MARGIN, ROUGH_CELL, ground_height

    amplitude = TerrainParams().rough_amplitude
    ground = make_ground("rough", 3)
    x, y, z, hx, hy, hz = np.asarray(ground.boxes)[:, :6].T
    cells = int(round((PERIOD + 2 * MARGIN) / ROUGH_CELL))
    assert len(x) == cells * cells
    np.testing.assert_allclose(hx, ROUGH_CELL / 2)
    np.testing.assert_allclose(hy, ROUGH_CELL / 2)
    np.testing.assert_allclose(np.sort(np.unique(np.round(x, 6))), -PERIOD / 2 - MARGIN + (np.arange(cells) + 0.5) * ROUGH_CELL)
    top = z + hz
    assert np.abs(top).max() <= amplitude and top.std() > amplitude / 4  # bumpy, within the amplitude
    assert (z - hz < -amplitude).all()  # every stone reaches below the lowest top
    by_cell = {(round(a, 6), round(b, 6)): t for a, b, t in zip(x, y, top)}
    repeats = 0
    for (a, b), t in by_cell.items():  # a stone within MARGIN of the period's edge has its twin one period on
        if a + PERIOD < PERIOD / 2 + MARGIN:
            assert by_cell[(round(a + PERIOD, 6), b)] == t
            repeats += 1
        if b + PERIOD < PERIOD / 2 + MARGIN:
            assert by_cell[(a, round(b + PERIOD, 6))] == t
            repeats += 1
    assert repeats == 2 * 20 * cells  # 20 columns (and rows) of stones repeat, in x and in y
    centre = np.array([x[0], x[1234]]), np.array([y[0], y[1234]])  # at stone centres (edges are shared)
    np.testing.assert_allclose(ground_height(ground, *centre), top[[0, 1234]], atol=1e-12)


def test_cobbles_are_a_training_ground_unlike_the_evaluations_rough():
    """The training cobbles come from the rough generator with other settings (larger stones,
    a wider height spread), so the evaluation's rough stays a ground the policy never met."""
    from agile_cli.choices import EVALUATION_TERRAINS, EXTRA_TRAINING_TERRAINS
    from agile_cli.env.terrain import COBBLE_CELL, ROUGH_CELL

    assert "cobbles" in EXTRA_TRAINING_TERRAINS and "cobbles" not in EVALUATION_TERRAINS
    params = TerrainParams()
    cobbles, rough = make_ground("cobbles", 0), make_ground("rough", 0)
    (cx, _, cz, chx, _, chz), (_, _, rz, rhx, _, rhz) = (np.asarray(g.boxes)[:, :6].T for g in (cobbles, rough))
    np.testing.assert_allclose(chx, COBBLE_CELL / 2)
    assert COBBLE_CELL > ROUGH_CELL and len(cx) < len(rz) / 3  # larger stones, fewer boxes
    c_top, r_top = cz + chz, rz + rhz
    assert np.abs(c_top).max() <= params.cobble_amplitude and np.abs(c_top).max() > params.rough_amplitude
    assert c_top.std() > 1.5 * r_top.std()
