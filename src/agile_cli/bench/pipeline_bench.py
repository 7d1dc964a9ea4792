"""`make bench-pipeline`: the default pipeline in a fresh run directory, timed per stage,
and the evaluation's headline figures next to the strength targets.

Every target (evaluation/targets.py: the sets paper, skills and transfer, each target declared
beside the experiment that measures it) reads one key of an evaluation's metrics.json
(experiment.summary.key) and compares it with a bound; the whole pipeline must also fit its
wall-clock budget.
With several seeds (`--seed 3 --seed 4 --seed 5`) each seed is its own run, and a target
is met when it holds on every seed (mean and range across seeds are reported too).
`keep_finished` keeps a seed whose bench already finished (its `bench-pipeline.json`) instead
of running it again, so the ~3 h of a three-seed bench can be spread over sessions; every
result names the code it ran (package source hash and git commit, from the run's manifest).
With a Ray address, each seed's bench is one Ray task (`pipeline/ray_backend.py`), running
`agile bench pipeline FILE --seed S` as its own process on a node; the table is the same.
"""

from __future__ import annotations

import hashlib
import json
import re
import tomllib
from pathlib import Path
from typing import Any

from agile_cli.bench.machine import bench_machine
from agile_cli.errors import AgileError
from agile_cli.evaluation.targets import read_targets, row_set
from agile_cli.pipeline.pipeline import load_pipeline, run_pipeline
from agile_cli.pipeline.runs import clear_run_dir
from agile_cli.run.lock import run_lock
from agile_cli.tracking.manifest import write_json_atomic

PIPELINE_BUDGET_S = 3600.0  # the pipeline on a 2-core laptop in one hour
BENCH_FILE = "bench-pipeline.json"  # a finished bench's result, in its run dir


def across_seeds(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Every target over the seeds' runs: the value per seed, mean and range, met on all.
    Targets are matched by name; one a seed's result lacks (an older target list) counts
    as not measured there, so it is not met. Results written before the sets had names
    ("version": "v1" / "v2") read as paper / skills."""
    per_seed = [{row["target"]: row for row in r["targets"]} for r in results]
    names = list(dict.fromkeys(name for rows in per_seed for name in rows))
    rows = []
    for name in names:
        first = next(seed[name] for seed in per_seed if name in seed)
        values = [seed[name]["value"] if name in seed else None for seed in per_seed]
        numbers = [v for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)]
        rows.append({"target": first["target"], "set": row_set(first), "bound": first["bound"], "values": values,
                     "mean": sum(numbers) / len(numbers) if numbers else None,
                     "min": min(numbers) if numbers else None, "max": max(numbers) if numbers else None,
                     "met": all(name in seed and seed[name]["met"] for seed in per_seed)})
    return rows


def seed_run_dirs(file: Path, seeds: list[int], run_dir: Path | None = None) -> list[Path]:
    """One run dir per seed, `<base>-s<seed>`; the default base is `bench-` and the file's
    run_dir without its own `-s<seed>` suffix (runs/pipeline-s3 -> runs/bench-pipeline-s4)."""
    pipe, _ = load_pipeline(file)
    if run_dir is None:
        run_dir = pipe.run_dir.with_name("bench-" + re.sub(r"-s\d+$", "", pipe.run_dir.name))
    base = Path(run_dir)
    return [base.with_name(f"{base.name}-s{seed}") for seed in seeds]


def bench_pipeline_seeds(file: Path, seeds: list[int], run_dir: Path | None = None, log=print, *,
                         keep_finished: bool = False, ray_address: str | None = None,
                         on_event=lambda event: None, on_done=lambda seed, run_dir, failure: None) -> dict[str, Any]:
    """`bench_pipeline` once per seed (run dirs from `seed_run_dirs`), and the targets across
    seeds. With `keep_finished`, a seed whose run dir holds a finished bench of the same file
    and seed is read back, not rerun (`"kept": true` in its result). With `ray_address`, the
    seeds left run as Ray tasks at once (`on_event` hears of their starts and epochs,
    `on_done(seed, run_dir, failure or None)` of their ends); seeds whose task failed are
    listed under "failed" ({seed, run_dir, reason}) and left out of the targets."""
    results: dict[int, dict[str, Any]] = {}
    todo = []
    for seed, seed_dir in zip(seeds, seed_run_dirs(file, seeds, run_dir)):
        kept = finished_bench(seed_dir, file, seed) if keep_finished else None
        if kept is not None:
            log(f"seed {seed}: kept the finished bench in {seed_dir} (code {kept['code']['git_commit'] or '?'})")
            results[seed] = kept
        elif ray_address is None:
            results[seed] = bench_pipeline(file, seed_dir, log=log, seed=seed)
        else:
            todo.append((seed, seed_dir))
    failed = _seeds_on_ray(file, todo, ray_address, results, on_event, on_done) if todo else []
    done = [results[s] for s in seeds if s in results]
    targets = across_seeds(done) if done and all(r["targets"] for r in done) else []
    return {"seeds": seeds, "runs": done, "targets": targets, "targets_met": sum(r["met"] for r in targets),
            "total_seconds": round(sum(r["total_seconds"] for r in done), 1), "failed": failed}


class BenchSeedError(AgileError):
    """One seed's bench process ended without a result."""


def bench_seed_process(file: Path, seed: int, seed_dir: Path, on_event) -> dict[str, Any]:
    """One seed's bench as its own `agile bench pipeline FILE --seed S` process (a Ray task's
    work: the process owns the pipeline's threads and stop signals, as a sweep's trainings
    do), its output in <run dir>.log; its result read back from the run dir."""
    from agile_cli.pipeline import child
    from agile_cli.pipeline.sweep import RunEvent

    base = seed_dir.with_name(seed_dir.name.removesuffix(f"-s{seed}"))  # seed_run_dirs adds it back
    command = child.agile_command("bench", "pipeline", str(file), "--seed", str(seed), "--run-dir", str(base), "--json")
    log_path = seed_dir.with_name(seed_dir.name + ".log")
    seed_dir.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "a") as log:
        log.write(f"# {' '.join(command)}\n")
        log.flush()
        proc = child.start(command, log, own_session=True)
        on_event(RunEvent(seed_dir, "bench"))
        code = child.wait(proc, seed_dir / "metrics.jsonl", lambda n: on_event(RunEvent(seed_dir, "bench", n)))
    if code != 0:
        raise BenchSeedError(f"`agile bench pipeline` exited with {code}; see {log_path}")
    return json.loads((seed_dir / BENCH_FILE).read_text())


def _seeds_on_ray(file: Path, todo: list[tuple[int, Path]], address: str, results: dict[int, dict[str, Any]],
                  on_event, on_done) -> list[dict[str, Any]]:
    """The seeds of `todo` as Ray tasks; their results go into `results`; returns the failed ones."""
    from agile_cli.pipeline import ray_backend

    _, cfg = load_pipeline(file)
    threads = max(cfg.torch_threads, cfg.env.threads)
    file = Path(file).absolute()  # the workers' current folder is not ours
    tasks = [ray_backend.Task(seed_dir.name, bench_seed_process, (file, seed, Path(seed_dir).absolute()), threads)
             for seed, seed_dir in todo]
    failed = []

    def done(task, result, failure, last) -> None:
        seed, seed_dir = task.args[1], task.args[2]
        if failure is None:
            results[seed] = result
        else:
            failed.append({"seed": seed, "run_dir": str(seed_dir), "reason": failure})
        on_done(seed, seed_dir, failure)

    with ray_backend.connected(address) as ray:
        ray_backend.check_nodes(ray, tasks[0].args[2].parent, threads)
        ray_backend.run_tasks(ray, tasks, done, on_event)
    return failed


def finished_bench(run_dir: Path, file: Path, seed: int) -> dict[str, Any] | None:
    """The result of a bench that finished in `run_dir` for this file and seed, else None
    (none there, unreadable, another file or seed, or the file edited since: those are rerun;
    a result from before `file_sha256` was recorded is matched by the file's name)."""
    try:
        result = json.loads((Path(run_dir) / BENCH_FILE).read_text())
    except (OSError, ValueError):
        return None
    if result.get("seed") != seed or Path(result.get("file", "")).name != Path(file).name:
        return None
    digest = file_digest(file)
    if result.get("file_sha256", digest) != digest:  # the file was edited since
        return None
    return {**result, "run_dir": str(run_dir), "kept": True, "code": result.get("code") or run_code(run_dir)}


def file_digest(file: Path) -> str:
    return hashlib.sha256(Path(file).read_bytes()).hexdigest()


def run_code(run_dir: Path) -> dict[str, Any]:
    """The code a run was trained with, from its manifest."""
    try:
        manifest = json.loads((Path(run_dir) / "manifest.json").read_text())
    except (OSError, ValueError):
        return {"code_version": None, "git_commit": None, "git_dirty": None}
    git = manifest.get("git") or {}
    return {"code_version": manifest.get("code_version"), "git_commit": git.get("commit"), "git_dirty": git.get("dirty")}


def bench_pipeline(file: Path, run_dir: Path | None = None, log=print, seed: int | None = None) -> dict[str, Any]:
    """Run the pipeline of `file` in a fresh `run_dir` (default: the file's run_dir with a
    `bench-` prefix), with the file's seed or `seed`; returns stage timings, the target
    table and the machine."""
    pipe, _ = load_pipeline(file)
    run_dir = Path(run_dir) if run_dir is not None else pipe.run_dir.with_name(f"bench-{pipe.run_dir.name}")
    data = tomllib.loads(Path(file).read_text())
    data["pipeline"]["run_dir"] = str(run_dir)
    if seed is not None:
        data["seed"] = seed
    import tomli_w

    run_dir.parent.mkdir(parents=True, exist_ok=True)
    bench_file = run_dir.parent / f"{run_dir.name}.toml"
    bench_file.write_text(tomli_w.dumps(data))
    timings: dict[str, float] = {}
    # fresh, but only once the run's lock is held: a second bench of the same folder is refused
    # instead of deleting the first one's files under it
    with run_lock(run_dir, f"agile bench pipeline {file}"):
        clear_run_dir(run_dir)
        outcomes = run_pipeline(bench_file, log=log, timings=timings)
    if any(o.status == "interrupted" for o in outcomes.values()):  # Ctrl-C: a cut-short pipeline
        raise KeyboardInterrupt  # measures nothing, and leaves no result that --keep-finished would keep
    curriculum = outcomes["curriculum"].detail if "curriculum" in outcomes else {}
    metrics_file = run_dir / "evaluate" / "metrics.json"
    targets = read_targets(metrics_file.parent) if metrics_file.exists() else []
    total = sum(timings.values())
    result = {
        "file": str(file), "file_sha256": file_digest(file), "seed": data.get("seed"), "run_dir": str(run_dir), "stage_seconds": timings, "total_seconds": round(total, 1),
        "budget_seconds": PIPELINE_BUDGET_S, "within_budget": total <= PIPELINE_BUDGET_S,
        "curriculum": {**{k: curriculum.get(k) for k in ("status", "terrain_reached", "transitions")},
                       **({"levels_reached": curriculum["levels_reached"]} if "levels_reached" in curriculum else {})},
        "targets": targets, "targets_met": sum(r["met"] for r in targets), "code": run_code(run_dir), "machine": bench_machine(),
    }
    write_json_atomic(run_dir / BENCH_FILE, result)
    return result
