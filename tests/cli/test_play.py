"""`agile play`: keyboard mapping, and a clear message without a display."""

import numpy as np
from typer.testing import CliRunner

from agile_cli.cli.main import app
from agile_cli.cli.play import KEY_COMMA, KEY_LEFT, KEY_SPACE, KEY_UP, apply_key


def test_keys_change_the_command_within_the_training_ranges():
    c = np.zeros(3)
    c = apply_key(c, KEY_UP)
    c = apply_key(c, KEY_LEFT)
    c = apply_key(c, KEY_COMMA)
    np.testing.assert_allclose(c, [0.25, 0.25, 0.5])
    for _ in range(20):
        c = apply_key(c, KEY_UP)
    assert c[0] == 2.0
    np.testing.assert_array_equal(apply_key(c, KEY_SPACE), [0, 0, 0])


def test_play_without_display_points_to_video(tmp_path, monkeypatch):
    from agile_cli.pipeline import runs
    from agile_cli.rl.config import resolve_config

    runs.start_training(resolve_config("smoke", overrides=["epochs=1", "torch_threads=1"]), tmp_path / "r")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    result = CliRunner().invoke(app, ["play", str(tmp_path / "r")])
    assert result.exit_code == 2
    assert "--video" in result.output and "no display" in result.output
