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
