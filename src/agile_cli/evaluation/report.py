"""The evaluation's outputs: `report.md`, `metrics.json`, one PNG per experiment, `episodes.mcap`.

`write_report` takes the experiments' results and writes, into one folder:
  report.md       a section per experiment: what the paper shows, how the numbers here
                  are defined, a table of headline numbers, a table per group, the figure
                  and (with --video) the clip;
  metrics.json    the same numbers, machine-readable (NaN written as null);
  <name>.png      the figures (each experiment's `plot`);
  episodes.mcap   the experiments' representative episodes for Foxglove (`evaluation.foxglove`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agile_cli.evaluation.experiments import EXPERIMENTS, ExperimentResult
from agile_cli.evaluation.foxglove import write_episodes_mcap
from agile_cli.evaluation.video import VideoResult, clip_name
from agile_cli.jsonable import plain_json
from agile_cli.tracking.manifest import write_json_atomic

REPORT_FILE = "report.md"
METRICS_FILE = "metrics.json"
MCAP_FILE = "episodes.mcap"
CLIPS_DIR = "clips"


def _fmt(value: Any) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.3g}"
    return str(value)


def markdown_table(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Markdown lines of a table, one column per key (in first-seen order)."""
    if not rows:
        return []
    columns = list(dict.fromkeys(key for row in rows for key in row))
    lines = ["| " + " | ".join(c.replace("_", " ") for c in columns) + " |",
             "|" + "|".join("---" for _ in columns) + "|"]
    lines += ["| " + " | ".join(_fmt(row.get(c)).replace("|", "\\|") for c in columns) + " |" for row in rows]
    return lines


def _section(result: ExperimentResult, figure: Path, clip: str | None) -> list[str]:
    lines = [f"## {result.title}", "", f"**Paper.** {result.paper}", "", f"**Here.** {result.definitions}", ""]
    if result.easier:
        lines += [f"**Easier here.** {result.easier}", ""]
    lines += markdown_table([{"quantity": key, "value": value} for key, value in result.summary.items()])
    lines += ["", *markdown_table(result.groups), "", f"![{result.name}]({figure.name})", ""]
    if clip:
        lines += [f"Clip: [{clip}]({CLIPS_DIR}/{clip})", ""]
    return lines


def write_report(results: Sequence[ExperimentResult], out_dir: Path, *, context: dict[str, Any],
                 videos: VideoResult | None = None, preamble: Sequence[str] = (),
                 extra_experiments: dict[str, Any] | None = None) -> dict[str, Path]:
    """Write all outputs into `out_dir`; `context` (run, controller, source, seed, timings, ...)
    heads the report and metrics.json, `preamble` (markdown lines) comes before the experiments;
    `extra_experiments` ({name: {title, summary, groups}}) join metrics.json's experiments (the
    robot description's flat check, which the preamble reports).
    Returns the paths written, by kind."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    figures = {r.name: EXPERIMENTS[r.name].plot(r, out_dir) for r in results}
    episodes = [episode for r in results for episode in r.episodes]
    mcap_path = out_dir / MCAP_FILE
    starts = write_episodes_mcap(mcap_path, episodes)
    clips = {path.name for path in videos.files} if videos else set()

    lines = [f"# Evaluation of {context.get('run', '?')}", ""]
    lines += [f"- {key}: {_fmt(value)}" for key, value in context.items() if not isinstance(value, dict)]
    lines += [f"- metrics: [{METRICS_FILE}]({METRICS_FILE}); episodes for Foxglove: [{MCAP_FILE}]({MCAP_FILE}) "
              f"({len(episodes)} episodes end to end; open the file in Foxglove, add a 3D panel (frames "
              "`<episode>/trunk`, `<episode>/<leg>_foot` under `world`) and plot e.g. `/<episode>/joints.positions[0]` "
              "or `/<episode>/body.lin_vel.x` against `/<episode>/command.vx`)"]
    if videos is not None:
        lines.append(f"- video: {len(videos.files)} clips rendered with MUJOCO_GL={videos.backend}" if videos.backend
                     else f"- video: skipped, {videos.error}")
    lines += ["", "Robots are evaluated on the nominal model (no domain randomization, pushes or sensor noise) with "
              "deterministic actions, all robots of an experiment in one batch; fallen robots are not reset. In the group "
              "tables, times, speeds, tilts and frequencies are medians over the group's robots (tracking errors: "
              "means), and fractions are between 0 and 1.", "", *preamble]
    for r in results:
        representative = clip_name(r.episodes[0].label) if r.episodes else None
        lines += _section(r, figures[r.name], representative if representative in clips else None)
    report_path = out_dir / REPORT_FILE
    report_path.write_text("\n".join(lines), encoding="utf-8")

    metrics = {
        "context": plain_json(context),
        "experiments": {**{r.name: r.metrics() for r in results}, **plain_json(extra_experiments or {})},
        "episodes_mcap": {"file": MCAP_FILE, "episode_start_s": starts},
        "video": None if videos is None else {"backend": videos.backend, "error": videos.error,
                                               "files": [f"{CLIPS_DIR}/{p.name}" for p in videos.files]},
    }
    metrics_path = out_dir / METRICS_FILE
    write_json_atomic(metrics_path, metrics)
    return {"report": report_path, "metrics": metrics_path, "mcap": mcap_path, **{f"figure_{k}": v for k, v in figures.items()}}
