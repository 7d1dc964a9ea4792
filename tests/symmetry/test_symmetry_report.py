"""Fig. 6 (data symmetry loss): the statistics of `agile_cli.symmetry.report` against
hand-computed values, reading run directories (resumed, truncated, metrics-only),
grouping and its errors, the sweep file and runner, and one end-to-end CI-size sweep
followed by the report and its figure."""

import json
import math
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import pytest
import typer

from typer.testing import CliRunner

from agile_cli.cli.console import console, err_console
from agile_cli.cli.app import AgileGroup
from agile_cli.cli.symmetry_cmds import register
from agile_cli.pipeline.sweep import (
    PlannedRun, SweepError, load_sweep, next_action, plan_sweep, train_command,
)
from agile_cli.rl.checkpoint import checkpoint_path, save_checkpoint
from agile_cli.rl.config import resolve_config
from agile_cli.run.compare import expand_run_paths
from agile_cli.run.summary import load_run
from agile_cli.symmetry.fig6 import plot_fig6
from agile_cli.run.layout import RunError
from agile_cli.symmetry.report import build_report, differing_fields, group_runs
from agile_cli.symmetry import stats
from agile_cli.symmetry.stats import (
    binomial_sign_test, first_persistent_epoch, mean_ci, permutation_p_value, run_ratio_interval, t_quantile,
)
from agile_cli.tracking.manifest import MetricsLog, RunManifest, config_hash
from agile_cli.tracking.mcap_log import McapLogWriter

REPO = Path(__file__).resolve().parents[2]


@contextmanager
def console_width(width: int):
    """The CLI's consoles as if the terminal were `width` columns wide."""
    saved = console.width, err_console.width
    console.width = err_console.width = width
    try:
        yield
    finally:
        console.width, err_console.width = saved


def cli() -> typer.Typer:
    app = typer.Typer(cls=AgileGroup)  # the agile group: AgileError -> one error line
    register(app)
    return app


# ------------------------------------------------------------------------------- statistics


@pytest.mark.parametrize("p, df, expected", [
    # two-sided 95% values of a printed t table, and two other quantiles
    (0.975, 1, 12.706204736), (0.975, 2, 4.302652730), (0.975, 4, 2.776445105),
    (0.975, 9, 2.262157163), (0.975, 30, 2.042272456), (0.995, 3, 5.840909310), (0.9, 5, 1.475884049),
])
def test_t_quantile_matches_the_table(p, df, expected):
    assert t_quantile(p, df) == pytest.approx(expected, abs=1e-8)
    assert t_quantile(1 - p, df) == pytest.approx(-expected, abs=1e-8)


def test_t_quantile_tends_to_the_normal_and_rejects_bad_arguments():
    assert t_quantile(0.975, 1e7) == pytest.approx(1.959963985, abs=1e-5)
    with pytest.raises(ValueError):
        t_quantile(1.0, 3)
    with pytest.raises(ValueError):
        t_quantile(0.9, 0)


def test_mean_ci_by_hand():
    ci = mean_ci([1.0, 2.0, 3.0])  # mean 2, sd 1, half width t(0.975, 2) / sqrt(3)
    half = 4.302652730 / math.sqrt(3)
    assert (ci.mean, ci.n) == (2.0, 3)
    assert ci.low == pytest.approx(2 - half) and ci.high == pytest.approx(2 + half)
    assert ci.excludes(1.0) == 0 and mean_ci([1.5, 1.6, 1.7]).excludes(1.0) == 1 and mean_ci([0.5, 0.6, 0.7]).excludes(1.0) == -1
    single = mean_ci([1.3])
    assert (single.mean, single.low, single.high) == (1.3, None, None) and single.excludes(1.0) == 0


@pytest.mark.parametrize("k, n, expected", [
    (0, 5, 2 / 32), (5, 5, 2 / 32), (1, 10, 2 * 11 / 1024), (3, 10, 2 * (1 + 10 + 45 + 120) / 1024),
    (5, 10, 1.0), (0, 0, 1.0),
])
def test_binomial_sign_test_by_hand(k, n, expected):
    assert binomial_sign_test(k, n) == pytest.approx(expected, rel=1e-12)


def test_binomial_sign_test_handles_many_falls():
    assert binomial_sign_test(50_000, 100_000) == 1.0
    assert 0 < binomial_sign_test(49_000, 100_000) < 1e-9


def test_permutation_p_value_by_hand():
    # [1] against [2, 3, 4]: the 4 splits put 1, 2, 3 or 4 alone; |mean differences|
    # 2, 2/3, 2/3, 2; the observed one is 2, so p = 2 / 4
    assert permutation_p_value([1.0], [2.0, 3.0, 4.0]) == pytest.approx(0.5)
    assert permutation_p_value([1.0], [2.0]) == 1.0  # two splits, the same |difference|
    assert permutation_p_value([], [1.0]) is None
    # ten seeds against ten, completely separated: exact, 2 of C(20, 10) splits
    assert permutation_p_value([float(i) for i in range(10)], [float(i) for i in range(10, 20)]) == \
        pytest.approx(2 / 184_756, rel=1e-12)
    # interleaved values: mean difference (2s - 15) / 3 for a split whose first group sums
    # to s; |.| >= 1 (the observed, s = 6, counted with its ties) unless s is 7 or 8, which
    # 6 of the 20 splits sum to (025 034 124, 035 125 134): p = 14 / 20
    assert permutation_p_value([0.0, 2.0, 4.0], [1.0, 3.0, 5.0]) == pytest.approx(14 / 20)


def test_permutation_p_value_beyond_the_exact_limit_is_a_seeded_monte_carlo(monkeypatch):
    a, b = [0.1, 0.4, 0.35, 0.8, 0.5, 0.62], [0.3, 0.9, 1.1, 0.7, 1.3, 0.95]
    exact = permutation_p_value(a, b)
    monkeypatch.setattr(stats, "EXACT_PERMUTATION_LIMIT", 0)
    sampled = permutation_p_value(a, b)
    assert 0.005 < exact < 0.2 and sampled == pytest.approx(exact, abs=0.01)  # 20,000 resamples: sd ~0.002
    assert permutation_p_value(a, b) == sampled  # seeded: the same report twice
    assert permutation_p_value(b[:5], a) == permutation_p_value(a, b[:5])  # either group's cell of the table
    assert permutation_p_value([0.0] * 11, [1.0] * 11) == 1 / 20_001  # never 0


def test_run_interval_is_the_conservative_binomial_bound():
    # p = 0.6 over n = 100 independent robots: 0.6 +- 1.96 * 0.5 / 10
    low, high = run_ratio_interval(600, 400, 0, 100)
    z = 1.959963984540054
    assert low == pytest.approx((0.6 - z * 0.05) / (0.4 + z * 0.05)) and high == pytest.approx((0.6 + z * 0.05) / (0.4 - z * 0.05))
    assert low > 1.0  # significant with 100 robots ...
    assert run_ratio_interval(60, 40, 0, 16)[0] < 1.0  # ... not with 16
    # steps without a side shrink the effective number of robots: 200 robots, half "none"
    assert run_ratio_interval(60, 40, 100, 200) == pytest.approx((low, high))
    assert run_ratio_interval(0, 0, 10, 4) is None


def test_first_persistent_epoch_needs_consecutive_epochs_on_one_side():
    assert first_persistent_epoch([0, 1, 2, 3, 4, 5], [1, 1, 0, -1, -1, -1]) == 3
    assert first_persistent_epoch([0, 1, 2, 3], [1, 1, -1, -1]) is None  # side switches
    assert first_persistent_epoch([0, 1, 3, 4], [1, 1, 1, 1]) is None  # epoch 2 missing
    assert first_persistent_epoch([5, 6, 7], [1, 1, 1]) == 5


# ------------------------------------------------------------------------------- synthetic runs


def config(dr: bool = False, **overrides) -> dict:
    cfg = resolve_config("smoke", overrides=[f"env.randomization.enabled={str(dr).lower()}"]).model_dump(mode="json")
    cfg.update(overrides)
    return cfg


def epoch_record(epoch: int, left: int, right: int, reward: float = 0.1, falls=(0, 0)) -> dict:
    return {"epoch": epoch, "samples_left": left, "samples_right": right, "samples_none": 0,
            "left_right_ratio": left / right if right else None,
            "falls_left": falls[0], "falls_right": falls[1], "falls_none": 0, "episodes": sum(falls),
            "mean_reward": reward, "reward_terms": {}, "lr": None, "kl": None, "loss_policy": None,
            "loss_value": None, "entropy": None, "clip_fraction": None, "steps_per_s": None, "terrain": "flat"}


def write_manifest(run: Path, cfg: dict, seed: int, status: str = "finished") -> None:
    run.mkdir(parents=True, exist_ok=True)
    cfg = {**cfg, "seed": seed}
    RunManifest(run_id=run.name, command_line=["agile", "train"], config=cfg, config_hash=config_hash(cfg), seed=seed,
                git={}, code_version="test", versions={}, host={}, threads={}, start_time="2026-01-01T00:00:00+00:00",
                status=status).save(run / "manifest.json")


def write_segment(path: Path, records: list[dict], resume_at: int | None = None) -> None:
    with McapLogWriter(path) as log:
        if resume_at is not None:
            log.write("/event", {"kind": "resume", "epoch": resume_at})
        for record in records:
            log.write("/epoch", record)
            log.flush()


def make_run(run: Path, seed: int, ratios: list[float], cfg: dict | None = None, falls=(0, 0)) -> Path:
    """A finished run whose epoch e has left/right samples in the ratio ratios[e]."""
    write_manifest(run, cfg or config(), seed)
    total = 32 * 8
    records = [epoch_record(e, round(total * r / (1 + r)), total - round(total * r / (1 + r)), 0.01 * e, falls)
               for e, r in enumerate(ratios)]
    write_segment(run / "rollouts.mcap", records)
    return run


def test_resumed_and_truncated_run_is_read_like_one_clean_run(tmp_path):
    run = tmp_path / "run"
    write_manifest(run, config(), seed=3, status="running")
    # segment 0: epochs 0-5, then killed; the resume continued from the checkpoint of epoch 2
    write_segment(run / "rollouts.mcap", [epoch_record(e, 100, 100, falls=(1, 0)) for e in range(6)])
    # segment 1: epochs 3-5 again (other counts), killed while epoch 5's chunk was written
    seg1 = run / "rollouts.001.mcap"
    with McapLogWriter(seg1) as log:
        log.write("/event", {"kind": "resume", "epoch": 3})
        for e in (3, 4, 5):
            log.write("/epoch", epoch_record(e, 150, 100, falls=(0, 2)))
            log.flush()
            if e == 4:
                through_epoch_4 = seg1.stat().st_size
    with open(seg1, "r+b") as f:
        f.truncate(through_epoch_4 + 10)
    # metrics.jsonl (truncated to epoch 2 on resume, then appended): one epoch further than the MCAP
    metrics = MetricsLog(run / "metrics.jsonl")
    for e in range(3):
        metrics.append(epoch_record(e, 100, 100, falls=(1, 0)))
    for e in (3, 4, 5, 6):
        metrics.append(epoch_record(e, 150, 100, reward=0.5, falls=(0, 2)))

    data = load_run(run)
    assert [e.epoch for e in data.epochs] == list(range(7))
    by_epoch = {e.epoch: e for e in data.epochs}
    assert [by_epoch[e].ratio for e in range(3)] == [1.0] * 3
    assert all(by_epoch[e].ratio == 1.5 for e in (3, 4, 5, 6))  # segment 0's stale 3-5 are gone
    sources = {e.epoch: e.source for e in data.epochs}
    assert sources[3] == "mcap" and sources[6] == "metrics"
    assert (data.seed, data.status) == (3, "running")


def test_truncated_segment_keeps_every_complete_epoch(tmp_path):
    run = tmp_path / "run"
    write_manifest(run, config(), seed=0, status="running")
    log_path = run / "rollouts.mcap"
    with McapLogWriter(log_path) as log:
        for e in range(4):
            log.write("/epoch", epoch_record(e, 100 + e, 100))
            log.flush()
            if e == 1:
                through_epoch_1 = log_path.stat().st_size
    with open(log_path, "r+b") as f:
        f.truncate(through_epoch_1 + 10)  # no footer, no index, a torn chunk
    assert [(e.epoch, e.samples_left) for e in load_run(run).epochs] == [(0, 100), (1, 101)]


def test_metrics_only_run_and_run_without_data(tmp_path):
    run = tmp_path / "metrics-only"
    write_manifest(run, config(), seed=1)
    log = MetricsLog(run / "metrics.jsonl")
    log.append(epoch_record(0, 120, 80))
    assert [(e.ratio, e.source) for e in load_run(run).epochs] == [(1.5, "metrics")]

    empty = tmp_path / "empty"
    write_manifest(empty, config(), seed=1)
    with pytest.raises(RunError, match="neither a rollout log .* nor metrics.jsonl"):
        load_run(empty)


def test_path_errors(tmp_path):
    with pytest.raises(RunError, match="no runs given"):
        expand_run_paths([])
    with pytest.raises(RunError, match="no run directory matches"):
        expand_run_paths([str(tmp_path / "nothing" / "*")])
    (tmp_path / "plain").mkdir()
    with pytest.raises(RunError, match="not a run directory"):
        load_run(tmp_path / "plain")
    with pytest.raises(RunError, match="no such run directory"):
        load_run(tmp_path / "missing")


def test_glob_skips_the_sweep_logs_next_to_runs(tmp_path):
    make_run(tmp_path / "a-s0", 0, [1.0])
    (tmp_path / "a-s0.log").write_text("log")
    (tmp_path / "notes.log").write_text("not a sweep log")
    assert expand_run_paths([str(tmp_path / "a-s*")]) == [tmp_path / "a-s0"]
    assert tmp_path / "notes.log" in expand_run_paths([str(tmp_path / "*")])  # and load_run will reject it


# ------------------------------------------------------------------------------- grouping


def test_grouping_by_a_config_field_ignores_seeds_and_threads(tmp_path):
    runs = [
        load_run(make_run(tmp_path / "dr-s0", 0, [1.0], config(dr=True))),
        load_run(make_run(tmp_path / "no-s1", 1, [1.0], config(dr=False, torch_threads=2))),
        load_run(make_run(tmp_path / "no-s0", 0, [1.0], config(dr=False))),
    ]
    groups = group_runs(runs)
    assert [g.label for g in groups] == ["env.randomization.enabled=false", "env.randomization.enabled=true"]
    assert [r.seed for r in groups[0].runs] == [0, 1]
    with pytest.raises(RunError, match="no field 'env.nope'"):
        group_runs(runs, "env.nope")
    with pytest.raises(RunError, match="--group-by env: a section of the config, not a field; .*env.num_envs"):
        group_runs(runs, "env")


def test_mixed_configs_in_a_group_are_an_error_naming_the_fields(tmp_path):
    runs = [load_run(make_run(tmp_path / "a", 0, [1.0], config(epochs=3))),
            load_run(make_run(tmp_path / "b", 1, [1.0], config(epochs=5)))]
    assert list(differing_fields(runs)) == ["epochs"]
    with pytest.raises(RunError, match=r"(?s)differ in config fields.*epochs: .*a=3, .*b=5.*--allow-mixed"):
        group_runs(runs)
    assert len(group_runs(runs, allow_mixed=True)[0].runs) == 2
    assert [g.label for g in group_runs(runs, "epochs")] == ["epochs=3", "epochs=5"]


def test_group_statistics_and_figure(tmp_path):
    # 4 seeds drifting to the left (ratio up), 4 seeds staying near 1
    for seed in range(4):
        make_run(tmp_path / f"no-dr-s{seed}", seed, [1.0 + 0.08 * e * (1 + 0.1 * seed) for e in range(30)],
                 config(dr=False), falls=(3, 1))
        make_run(tmp_path / f"dr-s{seed}", seed, [1.0 + 0.01 * (-1) ** (e + seed) for e in range(25 + seed)],
                 config(dr=True), falls=(1, 1))
    report = build_report([str(tmp_path / "*")])
    no_dr, dr = report.groups
    assert no_dr.label.endswith("false") and len(no_dr.runs) == 4
    # epoch 0: every ratio is 1 -> no spread; later the band lies above 1 for good
    assert no_dr.ratio.mean[0] == pytest.approx(1.0)
    assert no_dr.first_significant_epoch is not None and 0 < no_dr.first_significant_epoch < 10
    assert dr.first_significant_epoch is None
    assert dr.final_epoch == 24  # the shortest run of the group ends there
    assert no_dr.final_ratio.mean == pytest.approx(sum(r.final_ratio for r in no_dr.runs) / 4)
    assert (no_dr.falls_left, no_dr.falls_right) == (4 * 30 * 3, 4 * 30)
    assert no_dr.falls_p_value < 1e-10 and dr.falls_p_value == 1.0
    assert no_dr.significant_runs == 4  # 32 robots: per-run drift beyond +-1.96*0.5/sqrt(32)
    json.dumps(report.to_dict())  # JSON-able throughout
    png = plot_fig6(report, tmp_path / "fig" / "fig6.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ------------------------------------------------------------------------------- sweeps


def write_sweep(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "sweep.toml"
    path.write_text(body)
    return path


SWEEP = """
[sweep]
name = "t"
preset = "smoke"
seeds = [0, 1]
set = ["epochs=1"]
[[sweep.groups]]
name = "a"
set = ["env.randomization.enabled=false"]
[[sweep.groups]]
name = "b"
set = ["env.randomization.enabled=true"]
"""


@pytest.mark.parametrize("body, message", [
    (SWEEP.replace("seeds = [0, 1]", "seeds = [0, 0]"), "seeds repeat"),
    (SWEEP.replace('name = "b"', 'name = "a"'), "group names repeat"),
    (SWEEP.replace('name = "a"', 'name = "a/b"'), "sweep.groups.0.name"),
    (SWEEP.replace("preset =", "presets ="), "sweep.presets"),
    (SWEEP + "\n[other]\n", "other"),
    ("[sweep\n", "not valid TOML"),
])
def test_sweep_file_errors_name_the_field(tmp_path, body, message):
    with pytest.raises(SweepError, match=message):
        load_sweep(write_sweep(tmp_path, body))


def test_sweep_plan_and_actions(tmp_path):
    spec = load_sweep(write_sweep(tmp_path, SWEEP))
    planned = plan_sweep(spec, tmp_path / "runs")
    assert [(r.group, r.seed, r.run_dir.name) for r in planned] == [("a", 0, "a-s0"), ("b", 0, "b-s0"),
                                                                     ("a", 1, "a-s1"), ("b", 1, "b-s1")]
    run = planned[0]
    assert run.log_path == run.run_dir.parent / "a-s0.log"
    start = train_command(run, "start")
    assert start[1:4] == ["-m", "agile_cli.cli.entry", "train"] and start[-3:] == ["--run-dir", str(run.run_dir), "--quiet"]
    assert start[start.index("--set", start.index("epochs=1")) + 1] == "env.randomization.enabled=false"
    assert next_action(run)[0] == "start"
    cfg = resolve_config("smoke", overrides=["epochs=1", "env.randomization.enabled=false"], seed=0).model_dump(mode="json")
    write_manifest(run.run_dir, cfg, seed=0, status="interrupted")
    assert next_action(run)[0] == "restart"  # no checkpoint to resume from
    assert "--force" in train_command(run, "restart")
    ckpt = checkpoint_path(run.run_dir / "checkpoints", 0)
    save_checkpoint(ckpt, {"epoch": 0})
    assert next_action(run)[0] == "resume"
    # every checkpoint damaged: not "before its first checkpoint" (a restart would delete the
    # logged epochs), a conflict the sweep leaves alone
    intact = ckpt.read_bytes()
    ckpt.write_bytes(intact[: len(intact) // 2])
    action, detail = next_action(run)
    assert action == "conflict" and "no intact checkpoint" in detail and "move the run away" in detail
    ckpt.write_bytes(intact)
    assert train_command(run, "resume")[-3:] == ["--resume", str(run.run_dir), "--quiet"]
    (run.run_dir / "manifest.json").write_text(
        (run.run_dir / "manifest.json").read_text().replace('"interrupted"', '"finished"'))
    assert next_action(run)[0] == "skip"
    planned[1].run_dir.parent.mkdir(parents=True, exist_ok=True)
    planned[1].run_dir.write_text("not a run\n")
    action, detail = next_action(planned[1])
    assert action == "conflict" and "is a file, not a run folder" in detail
    planned[1].run_dir.unlink()
    write_manifest(planned[2].run_dir, {**cfg, "epochs": 7}, seed=1)
    action, detail = next_action(planned[2])
    assert action == "conflict" and "another config" in detail
    with pytest.raises(SweepError, match="group 'b', seed 0: .*ppo.nope"):
        plan_sweep(load_sweep(write_sweep(tmp_path, SWEEP.replace('"env.randomization.enabled=true"', '"ppo.nope=1"'))),
                   tmp_path / "runs")


def test_ray_missing_is_a_clear_message(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # makes `import ray` fail
    run = PlannedRun("a", 0, tmp_path / "a-s0", (), "hash", 1)
    from agile_cli.pipeline.ray_backend import run_sweep_on_ray

    with pytest.raises(SweepError, match=r"pip install agile-cli\[ray\]"):
        run_sweep_on_ray([run], "auto", on_done=print, on_event=print)


def test_ci_sweep_then_report_end_to_end(tmp_path, local_fig6_ci):
    """experiments/fig6-ci.toml: 2 groups x 2 seeds of the smoke preset (swept once per session
    by the `local_fig6_ci` fixture), then the report."""
    runner = CliRunner()
    result, root = local_fig6_ci.result, local_fig6_ci.root
    assert result.exit_code == 0, result.output
    assert "all 4 runs finished" in result.output
    assert result.output.count("started ") == 4  # off a terminal: a line per started run ...
    assert result.output.count(" -> finished in ") == 4  # ... and per finished one
    sweep_dir = root / "fig6-ci"
    assert sorted(p.name for p in sweep_dir.iterdir() if not p.name.startswith(".lock")) == sorted(
        f"{g}-s{s}{ext}" for g in ("no-dr", "dr") for s in (0, 1) for ext in ("", ".log"))
    assert not (sweep_dir / ".lock.json").exists()  # the sweep's lock is released when it ends
    print(f"CI sweep: {local_fig6_ci.seconds:.1f} s")

    # status lines are read by scripts: never wrapped, whatever the terminal width
    for width in (40, 200):
        with console_width(width):
            again = runner.invoke(cli(), ["sweep", str(REPO / "experiments" / "fig6-ci.toml"), "--runs-root", str(root)])
        assert again.exit_code == 0 and again.output.count("skip -> finished") == 4, (width, again.output)
        assert all(f"{sweep_dir / name}: skip -> finished" in again.output for name in ("no-dr-s0", "dr-s1"))

    figures = tmp_path / "figures"
    report = runner.invoke(cli(), ["symmetry-report", str(sweep_dir / "*"), "--out", str(figures), "--json",
                                   "--csv", str(figures / "fig6.csv")])
    assert report.exit_code == 0, report.output
    data = json.loads(report.stdout)
    assert [g["value"] for g in data["groups"]] == [False, True]
    for group in data["groups"]:
        assert [r["epochs"] for r in group["runs"]] == [3, 3] and group["ratio"]["n"] == [2, 2, 2]
        assert all(r["sources"] == {"mcap": 3} for r in group["runs"])
        assert group["samples_per_epoch"] == [32 * 8]
    assert (figures / "fig6.png").read_bytes()[:4] == b"\x89PNG"
    assert len((figures / "fig6.csv").read_text().splitlines()) == 1 + 2 * 3

    table = runner.invoke(cli(), ["symmetry-report", str(sweep_dir / "*"), "--out", str(figures)])
    assert table.exit_code == 0 and "false" in table.output and "fig6.png" in table.output
    empty = runner.invoke(cli(), ["symmetry-report", str(tmp_path / "nope" / "*")])
    assert empty.exit_code == 2 and "no run directory matches" in " ".join(empty.output.split())


def test_drift_size_direction_and_group_comparison_by_hand(tmp_path):
    """Seeds that drift strongly, each its own way, against seeds that stay balanced:
    abs_log_ratio sees the drift the group mean of L/R hides; the permutation test
    separates the groups; the sign test finds no shared direction."""
    import math

    drifting = [1.0, 1.0, 2.0, 2.0]  # second half: ln 2 = 0.693 ...
    for seed, flip in enumerate((1, -1, 1, -1)):
        make_run(tmp_path / f"drift-s{seed}", seed, [r ** flip for r in drifting])  # ... to the left or the right
    for seed in range(4):
        make_run(tmp_path / f"calm-s{seed}", seed, [1.0, 1.0, 1.05, 1.0 / 1.05])
    report = build_report([str(tmp_path / "*")], group_by="name")
    groups = {g.label: g for g in report.groups}
    assert set(groups) == {"calm", "drift"}
    drift, calm = groups["drift"], groups["calm"]
    # (256 samples per epoch: a ratio of 2 is 171 / 85, so within 1%)
    assert [r.abs_log_ratio for r in drift.runs] == pytest.approx([math.log(2)] * 4, rel=0.01)
    assert drift.abs_log_ratio["mean"] == pytest.approx(math.log(2), rel=0.01) and drift.abs_log_ratio["n"] == 4
    assert calm.abs_log_ratio["mean"] == pytest.approx(math.log(1.05), rel=0.1)
    assert drift.final_ratio.mean == pytest.approx((2 + 0.5 + 2 + 0.5) / 4, rel=0.01)
    assert (drift.drift_left, drift.drift_right) == (2, 2) and drift.sign_consistency_p == 1.0  # ... no shared side
    # rewards 0, 0.01, 0.02, 0.03 per epoch: the final reward (last <= 10 epochs) is their mean, every seed alike
    assert [r.final_reward for r in drift.runs] == pytest.approx([0.015] * 4)
    assert drift.final_reward["mean"] == pytest.approx(0.015) and drift.final_reward["n"] == 4
    # 4 vs 4 seeds, completely separated: exact permutation p = 2 / C(8, 4) = 2 / 70
    assert drift.comparisons["calm"] == pytest.approx(2 / 70, abs=1e-9)
    data = report.to_dict()
    assert {g["value"]: g["vs_calm_p" if g["value"] == "drift" else "vs_drift_p"] for g in data["groups"]} == \
        pytest.approx({"drift": 2 / 70, "calm": 2 / 70})


def test_a_group_of_one_seed_is_reported(tmp_path):
    """A sweep cut short after its first seed of one group (sweeps run seed by seed):
    the report is computed, not a traceback."""
    make_run(tmp_path / "calm-s0", 0, [1.0, 1.0, 1.05, 1.0])
    for seed in range(2):
        make_run(tmp_path / f"drift-s{seed}", seed, [1.0, 1.0, 2.0, 2.0])
    result = CliRunner().invoke(cli(), ["symmetry-report", str(tmp_path / "*"), "--group-by", "name", "--json",
                                        "--out", str(tmp_path / "figures")])
    assert result.exit_code == 0, result.output
    groups = {g["value"]: g for g in json.loads(result.output)["groups"]}
    # 3 splits of the three seeds into 1 + 2; only the observed one (calm alone) is as extreme: p = 1/3
    assert groups["calm"]["vs_drift_p"] == pytest.approx(1 / 3)
    assert groups["calm"]["abs_log_ratio"]["n"] == 1 and groups["calm"]["abs_log_ratio"]["low"] is None


@pytest.mark.parametrize("width", [40, 120])
def test_the_table_has_a_column_per_group_and_a_row_per_statistic(tmp_path, width):
    for seed in range(3):
        make_run(tmp_path / f"calm-s{seed}", seed, [1.0, 1.0, 1.05, 1.0])
        make_run(tmp_path / f"drifting-s{seed}", seed, [1.0, 1.0, 2.0, 2.0])
    with console_width(width):
        result = CliRunner().invoke(cli(), ["symmetry-report", str(tmp_path / "*"), "--group-by", "name",
                                            "--out", str(tmp_path / "figures")])
    assert result.exit_code == 0, result.output
    header = next(line for line in result.output.splitlines() if "calm" in line)
    assert "drifting" in header  # both names whole, side by side, at any width
    text = " ".join(result.output.split())
    assert "3/0 (0.25)" in text  # each group's seeds lean left: sign test 2 / 2**3
    if width == 120:  # 3 seeds against 3, completely separated: 2 of the C(6, 3) = 20 splits -> p = 0.1
        rows = {line.split("│")[1].strip(): [c.strip() for c in line.split("│")[2:4]]
                for line in result.output.splitlines() if line.startswith("│")}
        assert rows["runs (sig.)"][0] == "3 (0)" and rows["|ln L/R| vs calm (p)"] == ["-", "0.1"]
        assert rows["seeds drifting L/R (p)"] == ["3/0 (0.25)", "3/0 (0.25)"]


def test_seeds_falling_more_on_the_side_they_drift_away_from(tmp_path):
    """The paper's mechanism per seed: drifting left (more left samples), the falls lean
    right (the weak side). 4 such seeds, 1 the other way, 1 with even falls (not counted)."""
    for seed, (ratios, falls) in enumerate([([1.0, 2.0], (1, 3)), ([1.0, 2.0], (1, 2)), ([1.0, 0.5], (3, 1)),
                                            ([1.0, 0.5], (2, 1)), ([1.0, 2.0], (3, 1)), ([1.0, 2.0], (2, 2))]):
        make_run(tmp_path / f"g-s{seed}", seed, ratios, falls=falls)
    group = build_report([str(tmp_path / "*")], group_by="name").groups[0]
    assert (group.weak_side_falls, group.weak_side_seeds) == (4, 5)
    assert group.weak_side_p == pytest.approx(2 * (1 + 5) / 32)  # two-sided binomial, 4 of 5
    assert build_report([str(tmp_path / "g-s[01]")], group_by="name").groups[0].weak_side_p == pytest.approx(0.5)


def test_a_seed_twice_in_a_group_is_an_error_naming_both_runs(tmp_path):
    make_run(tmp_path / "g-s0", 0, [1.0, 1.2])
    make_run(tmp_path / "g-s0-copy" / "g-s0", 0, [1.0, 1.2])
    with pytest.raises(RunError, match="group g has seed 0 twice: .*g-s0 and .*g-s0-copy/g-s0"):
        build_report([str(tmp_path / "g-s0"), str(tmp_path / "g-s0-copy" / "g-s0")], group_by="name")


def test_seeds_drifting_the_same_way_are_a_consistent_direction(tmp_path):
    for seed in range(6):
        make_run(tmp_path / f"g-s{seed}", seed, [1.0, 1.0, 1.5, 1.5])
    group = build_report([str(tmp_path / "*")], group_by="name").groups[0]
    assert (group.drift_left, group.drift_right) == (6, 0)
    assert group.sign_consistency_p == pytest.approx(2 / 2**6)


def test_sigterm_to_the_sweep_alone_stops_its_trainings_after_a_checkpoint(tmp_path):
    """`kill SWEEP_PID` (SIGTERM to the sweep, not its process group) reaches the running
    training, which checkpoints and stops; the next run never starts; exit code 143."""
    body = SWEEP.replace('set = ["epochs=1"]', 'set = ["epochs=400", "env.threads=1", "torch_threads=1"]')
    sweep_file = write_sweep(tmp_path, body)
    proc = subprocess.Popen([sys.executable, "-m", "agile_cli.cli.entry", "sweep", str(sweep_file), "--runs-root",
                             str(tmp_path / "runs"), "--parallel", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    first = tmp_path / "runs" / "t" / "a-s0"
    deadline = time.time() + 120
    while not (first / "checkpoints" / "latest").exists() and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    out = proc.communicate(timeout=120)[0]
    assert proc.returncode == 143, out
    assert f"continue from their last checkpoints with: agile sweep {sweep_file}" in out and "Traceback" not in out
    manifest = RunManifest.load(first / "manifest.json")
    assert manifest.status == "interrupted"  # the training itself stopped cleanly, not killed with the sweep
    assert next_action(plan_sweep(load_sweep(sweep_file), tmp_path / "runs")[0])[0] == "resume"
    assert not (tmp_path / "runs" / "t" / "b-s0").exists()  # no new run started after the stop
    leftover = subprocess.run(["pgrep", "-f", str(first)], capture_output=True, text=True).stdout.strip()
    assert leftover == "", "a training outlived its sweep"


def test_a_stopped_sweep_starts_no_further_training(tmp_path):
    from agile_cli.pipeline import sweep as sweep_module

    planned = plan_sweep(load_sweep(write_sweep(tmp_path, SWEEP)), tmp_path / "runs")
    sweep_module.stop_running_trainings(None)
    try:
        outcome = sweep_module.run_one(planned[0])
    finally:
        sweep_module._stopping.clear()
    assert outcome.status == "interrupted" and outcome.returncode is None and "not started" in outcome.detail
    assert not planned[0].run_dir.exists() and not planned[0].log_path.exists()


def test_forwarding_a_stop_is_not_cut_short_by_a_second_signal(monkeypatch):
    """While the sweep passes SIGTERM on, another SIGTERM must not interrupt the loop (it would
    leave trainings not yet signalled running on)."""
    import os

    from agile_cli.interrupts import sigterm_as_interrupt
    from agile_cli.pipeline import sweep as sweep_module

    sent = []

    class Proc:
        def __init__(self, name):
            self.name = name

        def poll(self):
            return None

        def send_signal(self, signum):
            if not sent:
                os.kill(os.getpid(), signal.SIGTERM)  # a second stop arrives mid-loop
                time.sleep(0.05)
            sent.append((self.name, signum))

    monkeypatch.setattr(sweep_module, "_running", {Proc("a"), Proc("b"), Proc("c")})
    try:
        with sigterm_as_interrupt():
            sweep_module.stop_running_trainings(signal.SIGTERM)
    finally:
        sweep_module._stopping.clear()
    assert sorted(sent) == [("a", signal.SIGTERM), ("b", signal.SIGTERM), ("c", signal.SIGTERM)]


def test_a_second_sweep_of_the_same_folder_is_refused(tmp_path):
    """Two `agile sweep` of one sweep at once: the second is one `error:` line (exit 2), before
    it touches a run, instead of resuming the first one's runs while they train."""
    sweep_dir = tmp_path / "runs" / "t"
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from agile_cli.run.lock import run_lock\n"
                               f"with run_lock({str(sweep_dir)!r}, 'agile sweep (the first)'):\n"
                               "    print('held', flush=True); time.sleep(60)"], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        result = subprocess.run([sys.executable, "-m", "agile_cli.cli.entry", "sweep", str(write_sweep(tmp_path, SWEEP)),
                                 "--runs-root", str(tmp_path / "runs")], capture_output=True, text=True)
    finally:
        holder.kill()
        holder.wait()
    assert result.returncode == 2, result.stderr
    assert "error:" in result.stderr and "agile sweep (the first)" in result.stderr and "Traceback" not in result.stderr
    assert sorted(p.name for p in sweep_dir.iterdir() if not p.name.startswith(".")) == []  # no run started
