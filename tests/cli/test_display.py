"""The training display: a live table on a terminal, one plain line per epoch elsewhere."""

import io

from rich.console import Console

from agile_cli.cli import display
from agile_cli.cli.console import number

RECORD = {"epoch": 4, "terrain": "slopes", "mean_reward": 0.12345, "err_vx": 0.2, "err_vy": None, "err_wz": 0.5,
          "fall_rate": 0.25, "left_right_ratio": 1.5, "lr": 3e-4, "steps_per_s": 12345.6}


def test_off_a_terminal_every_epoch_is_one_plain_line_as_it_happens(capsys):
    with display.TrainDisplay(total_epochs=10) as show:  # pytest's stdout is not a terminal
        assert show.quiet and show.live is None
        show(RECORD)
        assert capsys.readouterr().out == ("epoch=4 terrain=slopes reward/step=0.123 |vx err|=0.200 |vy err|=- "
                                           "|wz err|=0.500 falls=25% L/R=1.500 lr=3.0e-04 steps/s=12,346\n")
    assert show.progress.tasks[0].completed == 5


def test_on_a_terminal_the_live_table_shows_the_last_epochs(monkeypatch):
    terminal = Console(file=io.StringIO(), force_terminal=True, width=200)
    monkeypatch.setattr(display, "console", terminal)
    with display.TrainDisplay(total_epochs=10, rows=2) as show:
        assert not show.quiet and show.live is not None
        for epoch in range(3):
            show({**RECORD, "epoch": epoch})
        assert [r["epoch"] for r in show.rows] == [1, 2]  # the table keeps the newest rows
    assert "slopes" in terminal.file.getvalue()


def test_numbers_in_tables():
    assert number(None) == "-" and number(0.12345) == "0.123" and number(0.25, "{:.0%}") == "25%"
    assert number(7, "{}") == "7" and number("slopes") == "slopes" and number(True) == "True"
