"""Experiment tracking: `agile runs list|compare|plot` and TensorBoard scalars."""

import json

import matplotlib.image
import pytest
from typer.testing import CliRunner

from agile_cli.cli.main import app
from agile_cli.pipeline import runs
from agile_cli.rl.config import resolve_config
from agile_cli.run.compare import compare_runs, config_differences
from agile_cli.run.summary import load_run
from agile_cli.tracking.curves import curve_lines, load_curves, plot_runs
from agile_cli.tracking.manifest import RunManifest

SMOKE = ["env.threads=2", "torch_threads=1", "epochs=3"]


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    runs.start_training(resolve_config("smoke", overrides=SMOKE, seed=1), root / "base")
    runs.start_training(resolve_config("smoke", overrides=[*SMOKE, "ppo.clip=0.3", "env.commands.vx=[-1.0, 1.0]"], seed=1),
                        root / "changed")
    return root


def test_compare_finds_exactly_the_changed_keys(two_runs):
    result = compare_runs([load_run(two_runs / "base"), load_run(two_runs / "changed")])
    assert result["config_differences"] == {"ppo.clip": [0.2, 0.3], "env.commands.vx": [[-2.0, 2.0], [-1.0, 1.0]]}
    assert [r["epochs"] for r in result["runs"]] == [3, 3]
    assert all(r["stages"]["train"] == "complete" and r["stages"]["curriculum"] == "missing" for r in result["runs"])
    cli = CliRunner().invoke(app, ["runs", "compare", str(two_runs / "base"), str(two_runs / "changed"), "--json"])
    assert cli.exit_code == 0, cli.output
    assert set(json.loads(cli.stdout)["config_differences"]) == {"ppo.clip", "env.commands.vx"}
    table = CliRunner().invoke(app, ["runs", "compare", str(two_runs / "base"), str(two_runs / "changed")])
    assert table.exit_code == 0 and "ppo.clip" in table.output and "ppo.lam" not in table.output


def test_identical_configs_have_no_differences():
    assert config_differences([{"a": {"b": 1}}, {"a": {"b": 1}}]) == {}
    assert config_differences([{"a": {"b": 1}}, {"a": {}}]) == {"a.b": [1, None]}


def test_plot_has_one_panel_per_metric_and_one_line_per_run(two_runs, tmp_path):
    # a third run "in progress": a copy of one run's metrics, cut after one epoch
    partial = tmp_path / "partial"
    partial.mkdir()
    (partial / "metrics.jsonl").write_text((two_runs / "base" / "metrics.jsonl").read_text().splitlines()[0] + "\n")
    curves = [load_curves(two_runs / "base"), load_curves(two_runs / "changed"), load_curves(partial)]
    out = tmp_path / "curves.png"
    fig = plot_runs(curves, ["reward", "err_vx", "fall_rate"], out)
    panels = [ax for ax in fig.axes if ax.get_visible() and ax.get_title()]
    assert [ax.get_title() for ax in panels] == ["reward per step", "|vx - cmd| (m/s)", "share of episodes that fell"]
    for ax in panels:
        lines = curve_lines(ax)
        assert [line.get_label() for line in lines] == ["base", "changed", "partial"]
        assert [len(line.get_xdata()) for line in lines] == [3, 3, 1]
    assert matplotlib.image.imread(out).shape[2] in (3, 4)  # a real PNG


def test_plot_marks_resumes_and_curriculum_transitions(tmp_path):
    run = tmp_path / "r"
    cfg = resolve_config("smoke", overrides=[*SMOKE, "epochs=1", "curriculum.reward_threshold=-1.0",
                                             "curriculum.patience_epochs=1", "curriculum.epochs_per_terrain=2"], seed=1)
    runs.start_training(cfg, run)
    runs.run_curriculum(run)
    curves = load_curves(run)
    assert [r["epoch"] for r in curves.records] == [0, 1, 2, 3, 4]  # train, then the stage's epochs
    assert curves.curriculum_start == 1 and curves.transitions == [(1, "steps")]
    fig = plot_runs([curves], ["reward"], tmp_path / "c.png")
    assert len(fig.axes[0].get_lines()) == 1 + 2  # the curve, the stage start, the transition


def test_plot_cli_rejects_an_unknown_metric(two_runs, tmp_path):
    result = CliRunner().invoke(app, ["runs", "plot", str(two_runs / "base"), "--metric", "nope", "--out", str(tmp_path / "x.png")])
    assert result.exit_code == 2 and "no run has nope" in result.output
    ok = CliRunner().invoke(app, ["runs", "plot", str(two_runs / "base"), str(two_runs / "changed"), "--out", str(tmp_path / "x.png")])
    assert ok.exit_code == 0 and (tmp_path / "x.png").read_bytes()[:4] == b"\x89PNG"


def test_list_filters_by_status_preset_and_glob(two_runs):
    path = two_runs / "changed" / "manifest.json"
    manifest = RunManifest.load(path)
    manifest.status = "interrupted"
    manifest.save(path)

    def names(*args):
        result = CliRunner().invoke(app, ["runs", "list", str(two_runs), "--json", *args])
        assert result.exit_code == 0, result.output
        return [r["name"] for r in json.loads(result.stdout)]

    assert names() == ["base", "changed"]
    assert names("--status", "finished") == ["base"]
    assert names("--status", "interrupted") == ["changed"]
    assert names("--preset", "smoke") == ["base", "changed"] and names("--preset", "paper") == []
    assert names("--glob", "ch*") == ["changed"]
    listed = json.loads(CliRunner().invoke(app, ["runs", "list", str(two_runs), "--json"]).stdout)[0]
    assert listed["samples"] == 3 * 32 * 8 and listed["wall_time_s"] > 0
    table = CliRunner().invoke(app, ["runs", "list", str(two_runs)])
    assert table.exit_code == 0 and "base" in table.output


def test_tensorboard_scalars_are_namespaced_and_indexed_by_env_steps(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = tmp_path / "r"
    runs.start_training(resolve_config("smoke", overrides=[*SMOKE, "log.tensorboard=true"], seed=1), run)
    events = EventAccumulator(str(run / "tb"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"train/mean_reward", "train/lr", "losses/loss_value", "losses/kl", "env/err_vx", "env/pushes",
            "symmetry/left_right_ratio", "symmetry/falls_left"} <= tags
    assert all(tag.split("/")[0] in ("train", "losses", "env", "symmetry") for tag in tags)
    assert [e.step for e in events.Scalars("train/mean_reward")] == [32 * 8, 2 * 32 * 8, 3 * 32 * 8]


def test_a_damaged_run_is_listed_as_unreadable_and_a_stage_missing_its_outputs_as_incomplete(two_runs, tmp_path):
    """One run's damaged metrics log does not hide the others; a stage marker whose listed
    output is gone is not shown complete."""
    import shutil

    for name in ("base", "changed"):
        shutil.copytree(two_runs / name, tmp_path / name)
    with open(tmp_path / "changed" / "metrics.jsonl", "a") as f:
        f.write("not json\n")
    (tmp_path / "base" / "train" / "policy.pt").unlink()
    listed = CliRunner().invoke(app, ["runs", "list", str(tmp_path), "--json"])
    assert listed.exit_code == 0, listed.output
    by_name = {r["name"]: r for r in json.loads(listed.stdout)}
    assert by_name["base"]["stages"]["train"] == "incomplete" and by_name["base"]["epochs"] == 3
    assert "corrupt metrics record" in by_name["changed"]["error"]
    table = CliRunner().invoke(app, ["runs", "list", str(tmp_path)])
    assert table.exit_code == 0 and "unreadable changed:" in " ".join(table.output.split())
    assert load_run(two_runs / "base", listing=True).stage_statuses()["train"] == "complete"  # the original


@pytest.mark.parametrize("width", [40, 80, 200])
def test_list_fits_the_terminal_by_leaving_columns_out_never_by_cutting_cells(two_runs, width):
    from agile_cli.cli.console import console

    saved, console.width = console.width, width
    try:
        result = CliRunner().invoke(app, ["runs", "list", str(two_runs)])
    finally:
        console.width = saved
    assert result.exit_code == 0, result.output
    table = [line for line in result.output.splitlines() if line[:1] in "┏┃┡│└"]
    assert "…" not in result.output and all(len(line) <= width for line in table)
    header = next(line for line in table if line.startswith("┃"))
    assert all(col in header for col in ("run", "status", "reward"))
    text = " ".join(result.output.split())
    if width == 200:
        assert "samples" in header and "not shown" not in text
    else:
        assert "samples" not in header and "samples" in text.split("not shown at this width:")[1]
