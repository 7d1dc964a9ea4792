"""`agile sweep` and `agile bench pipeline` on a real Ray cluster of two nodes, confined to
loopback: the cluster, its workers and every driver run inside a network namespace of
their own (`unshare --net`, holding only `lo`), with usage statistics and the dashboard
off, so that nothing of Ray ever listens on or talks to a real network. (Outside such a
namespace Ray binds the machine's external address even when told 127.0.0.1.)

Node 1 is the head; node 2 runs in a mount namespace of its own, where one test folder
is hidden under an empty tmpfs and another is read-only: the shared-folder check must name
it. One CPU each, so two runs at a time and a third one queues.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agile_cli.cli.main import app
from agile_cli.rl.checkpoint import load_checkpoint
from agile_cli.tracking.manifest import MetricsLog, RunManifest

pytest.importorskip("ray", reason="the ray extra is not installed (make test installs it)")

REPO = Path(__file__).resolve().parents[2]
ADDRESS = "127.0.0.1:6379"
RAY = str(Path(sys.executable).with_name("ray"))


class LoopbackNamespace:
    """A network namespace with only `lo` in it, held open by a `sleep` started with
    `unshare --net`; commands enter it with nsenter."""

    def __init__(self):
        if os.geteuid() != 0 or not (shutil.which("unshare") and shutil.which("nsenter")):
            pytest.skip("needs root and util-linux's unshare / nsenter for a network namespace of its own")
        own = os.readlink("/proc/self/ns/net")
        self.holder = subprocess.Popen(["unshare", "--net", "sleep", "900"], stderr=subprocess.PIPE, text=True)
        deadline = time.time() + 10
        while self.holder.poll() is None and os.readlink(f"/proc/{self.holder.pid}/ns/net") == own:
            if time.time() > deadline:
                break
            time.sleep(0.01)
        if self.holder.poll() is not None or os.readlink(f"/proc/{self.holder.pid}/ns/net") == own:
            reason = self.holder.stderr.read().strip() if self.holder.poll() is not None else "timed out"
            self.holder.kill()
            pytest.skip(f"cannot make a network namespace here (unshare --net: {reason})")
        self.ns = os.readlink(f"/proc/{self.holder.pid}/ns/net")
        self.run("ip", "link", "set", "lo", "up")
        links = self.run("ip", "-o", "link").stdout.split("\n")
        assert [line.split(":")[1].strip() for line in links if line] == ["lo"], links  # loopback only

    def command(self, *args: str) -> list[str]:
        return ["nsenter", f"--net=/proc/{self.holder.pid}/ns/net", *args]

    def run(self, *args: str, **kw) -> subprocess.CompletedProcess:
        kw.setdefault("check", True)
        return subprocess.run(self.command(*args), capture_output=True, text=True, stdin=subprocess.DEVNULL, **kw)

    def start_ray(self, *args: str, **kw) -> subprocess.CompletedProcess:
        """A `ray start` whose processes ignore SIGINT, as they do when the cluster is started
        in the background (`ray start ... &`, a service): the hard case for `ray.cancel`. In a
        session of its own, without the terminal: a Ray worker that touched the terminal of a
        test run in the background would be stopped by job control (SIGTTIN) and hang the test."""
        return self.run(*args, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
                        start_new_session=True, **kw)

    def members(self) -> list[int]:
        """The processes inside (every one of them started by this test)."""
        pids = []
        for entry in Path("/proc").iterdir():
            try:
                if entry.name.isdigit() and os.readlink(entry / "ns" / "net") == self.ns:
                    pids.append(int(entry.name))
            except OSError:  # ended meanwhile
                pass
        return pids

    def close(self) -> None:
        """Kill the cluster: every process in the namespace, by its pid (faster than `ray stop`)."""
        for pid in self.members():
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        self.holder.wait()


class Cluster:
    def __init__(self, ns: LoopbackNamespace, base: Path, env: dict):
        self.ns, self.base, self.env = ns, base, env

    def agile(self, *args: str, **kw) -> subprocess.Popen:
        """`agile ARGS` as a driver inside the namespace, output (stdout and stderr) piped. SIGINT
        as a terminal's Ctrl-C sends it: a test run in the background (CI) ignores SIGINT, and a
        child would inherit that (Python then installs no KeyboardInterrupt handler)."""
        return subprocess.Popen(self.ns.command(sys.executable, "-m", "agile_cli.cli.entry", *args), cwd=REPO,
                                env=self.env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL), **kw)

    def sweep(self, sweep_file: Path, runs_root: Path, timeout: float = 240) -> tuple[int, str, str]:
        proc = self.agile("sweep", str(sweep_file), "--ray-address", ADDRESS, "--runs-root", str(runs_root))
        out, err = proc.communicate(timeout=timeout)
        return proc.returncode, out, err


@pytest.fixture(scope="module")
def cluster():
    base = Path(tempfile.mkdtemp(prefix="agray-", dir="/tmp"))  # short: Ray's socket paths live under it
    for folder in ("shared", "hidden", "ro"):
        (base / folder).mkdir()
    ns = None
    try:
        ns = LoopbackNamespace()
        env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_TOKEN": secrets.token_hex(32),
               "RAY_enable_metrics_collection": "0"}
        started = time.perf_counter()
        ns.start_ray(RAY, "start", "--head", "--node-ip-address=127.0.0.1", "--port=6379", "--num-cpus=1",
               "--include-dashboard=false", "--disable-usage-stats", f"--temp-dir={base / 'ray'}", cwd=REPO, env=env)
        # node 2 sees base/hidden as an empty folder of its own and base/ro read-only
        ns.start_ray("unshare", "--mount", "--propagation", "private", "sh", "-c",
               f"mount -t tmpfs tmpfs {base / 'hidden'} && mount --bind -o ro {base / 'ro'} {base / 'ro'} && "
               f"exec {RAY} start --address={ADDRESS} --node-ip-address=127.0.0.1 --num-cpus=1 --disable-usage-stats",
               cwd=REPO, env=env)
        print(f"two-node cluster up in {time.perf_counter() - started:.1f} s")
        yield Cluster(ns, base, env)
    finally:
        if ns is not None:
            ns.close()
        shutil.rmtree(base, ignore_errors=True)


# ------------------------------------------------------------------------------- helpers
def epochs_of(run: Path) -> list[dict]:
    """The run's metrics per epoch without the wall-clock fields (the only ones that differ)."""
    return [{k: v for k, v in r.items() if not k.startswith("time") and "per_s" not in k}
            for r in MetricsLog.read(run / "metrics.jsonl")]


def assert_same_run(a: Path, b: Path) -> None:
    assert epochs_of(a) == epochs_of(b), (a, b)
    wa, wb = load_checkpoint(a / "train" / "policy.pt"), load_checkpoint(b / "train" / "policy.pt")
    for part in ("actor", "critic"):
        assert wa[part].keys() == wb[part].keys()
        assert all(wa[part][k].equal(wb[part][k]) for k in wa[part]), (a, b, part)


def own_lines(stderr: str) -> list[str]:
    """stderr without Ray's warning that this namespace has no route out (Ray looks for its
    address on the way to a public DNS server when told 127.0.0.1): that much is by design."""
    return [line for line in stderr.strip().splitlines() if "network_util.cc" not in line]


def without_paths(value):
    """A report's JSON without its runs' folders (the one thing that differs between two sweeps)."""
    if isinstance(value, dict):
        return {k: without_paths(v) for k, v in value.items() if k not in ("path", "run_dir")}
    return [without_paths(v) for v in value] if isinstance(value, list) else value


def write_sweep(path: Path, name: str, groups: list[str], epochs: int) -> Path:
    """A sweep of `groups` that all train the same config (the same seed): any of them is the
    uninterrupted reference of the others."""
    body = (f'[sweep]\nname = "{name}"\npreset = "smoke"\nseeds = [0]\n'
            f'set = ["epochs={epochs}", "env.threads=1", "torch_threads=1"]\n')
    body += "".join(f'\n[[sweep.groups]]\nname = "{g}"\nset = []\n' for g in groups)
    path.write_text(body)
    return path


def training_pid(run_dir: Path) -> int | None:
    """The pid of the `agile train` process writing `run_dir`, if one runs."""
    for entry in Path("/proc").iterdir():
        try:
            args = (entry / "cmdline").read_bytes().decode().split("\0") if entry.name.isdigit() else []
        except OSError:  # ended meanwhile
            continue
        if "train" in args and str(run_dir) in args:
            return int(entry.name)
    return None


def wait_for(check, timeout: float = 120, what: str = "") -> None:
    deadline = time.time() + timeout
    while not check():
        assert time.time() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def checkpointed_epochs(run: Path) -> int:
    latest = run / "checkpoints" / "latest"
    return int(latest.read_text().strip()[5:11]) + 1 if latest.exists() else 0


# ------------------------------------------------------------------------------- tests
def test_the_ray_sweep_equals_the_local_one_run_by_run_and_reports(cluster, local_fig6_ci, tmp_path):
    started = time.perf_counter()
    code, out, err = cluster.sweep(REPO / "experiments" / "fig6-ci.toml", cluster.base / "shared")
    took = time.perf_counter() - started
    assert code == 0, out + err
    assert "all 4 runs finished" in out and "as Ray tasks on" in out and "Traceback" not in err
    started_lines = [line for line in out.splitlines() if line.startswith("started ")]  # off a terminal: plain lines
    assert len(started_lines) == 4 and all(line.endswith(": start on 127.0.0.1") for line in started_lines), out
    print(f"fig6-ci: locally {local_fig6_ci.seconds:.1f} s, on the 2-node Ray cluster {took:.1f} s")
    names = [f"{g}-s{s}" for g in ("no-dr", "dr") for s in (0, 1)]
    for name in names:
        assert_same_run(cluster.base / "shared" / "fig6-ci" / name, local_fig6_ci.root / "fig6-ci" / name)

    # the report reads files only: run in this process (no Ray), on both sweeps
    reports = []
    for root in (cluster.base / "shared", local_fig6_ci.root):
        report = CliRunner().invoke(app, ["symmetry-report", str(root / "fig6-ci" / "*"), "--out", str(tmp_path), "--json"])
        assert report.exit_code == 0, report.output
        reports.append(json.loads(report.stdout)["groups"])
    assert [g["value"] for g in reports[0]] == [False, True]
    ray_report, local_report = (without_paths(r) for r in reports)  # the report names each run's folder
    for ray_group, local_group in zip(ray_report, local_report):
        differ = [k for k in ray_group if ray_group[k] != local_group[k]]
        assert differ == [], [(k, ray_group[k], local_group[k]) for k in differ]


def test_a_killed_worker_fails_its_run_alone_and_a_rerun_resumes_it_bit_identically(cluster, tmp_path):
    sweep_file = write_sweep(tmp_path / "kill.toml", "kill", ["a", "b"], epochs=6)
    runs = cluster.base / "shared"
    killed = runs / "kill" / "a-s0"
    driver = cluster.agile("sweep", str(sweep_file), "--ray-address", ADDRESS, "--runs-root", str(runs))
    wait_for(lambda: checkpointed_epochs(killed) >= 2 and training_pid(killed), what="a's second checkpoint")
    training = training_pid(killed)
    worker = int(Path(f"/proc/{training}/stat").read_text().rsplit(")", 1)[1].split()[1])  # its parent
    assert b"ray::" in Path(f"/proc/{worker}/cmdline").read_bytes()  # a Ray worker process
    os.kill(worker, signal.SIGKILL)
    out, err = driver.communicate(timeout=180)
    assert driver.returncode == 3, out + err  # some runs did not finish
    failed = [line for line in out.splitlines() if f"{killed}: " in line and "failed" in line]
    assert len(failed) == 1 and "Ray worker on node 127.0.0.1 died" in failed[0] and "rerun" in failed[0], out
    assert f"{runs / 'kill' / 'b-s0'}: start -> finished" in out  # the other run went on
    assert "1 of 2 runs did not finish: a-s0" in err and "Traceback" not in err
    # the kernel passed SIGTERM to the orphaned training (PR_SET_PDEATHSIG): it stopped at a checkpoint
    wait_for(lambda: training_pid(killed) is None, 60, "the orphaned training to stop")
    assert RunManifest.load(killed / "manifest.json").status == "interrupted"

    code, out, err = cluster.sweep(sweep_file, runs)
    assert code == 0, out + err + "\n" + "\n".join(Path(f"{killed}.log").read_text().splitlines()[-15:])
    assert f"{killed}: resume -> finished" in out and f"{runs / 'kill' / 'b-s0'}: skip -> finished" in out
    assert_same_run(killed, runs / "kill" / "b-s0")  # bit-identical to the uninterrupted twin


def test_stopping_the_driver_cancels_every_task_and_the_trainings_checkpoint(cluster, tmp_path):
    """Both signals in one go, on two drivers sharing the cluster's two CPUs: the SIGTERM
    driver's one run takes a CPU, one of the Ctrl-C driver's two runs the other, and its
    second queues. Ctrl-C first (so the CPU that SIGTERM frees cannot start the queued run)."""
    runs = cluster.base / "shared"
    sweeps = {code: write_sweep(tmp_path / f"stop-{code}.toml", f"stop-{code}", groups, epochs=400)
              for code, groups in ((143, ["a"]), (130, ["a", "b"]))}
    drivers = {}
    for code in (143, 130):  # one after the other: the SIGTERM driver's run holds its CPU first
        drivers[code] = cluster.agile("sweep", str(sweeps[code]), "--ray-address", ADDRESS, "--runs-root", str(runs))
        wait_for(lambda: any(checkpointed_epochs(r) >= 1 for r in (runs / f"stop-{code}").glob("*-s0")),
                 what=f"a run of stop-{code} to checkpoint")
    started = {code: sorted((runs / f"stop-{code}").glob("*-s0")) for code in drivers}
    assert len(started[143]) == 1 and len(started[130]) == 1, started  # two CPUs: the third run queues
    for code, signum in ((130, signal.SIGINT), (143, signal.SIGTERM)):
        driver = drivers[code]
        driver.send_signal(signum)
        out, err = driver.communicate(timeout=120)
        assert driver.returncode == code, out + err
        assert (f"continue from their last checkpoints with: agile sweep {sweeps[code]} --ray-address {ADDRESS}"
                in err), err
        assert "Traceback" not in err
        run = started[code][0]
        assert RunManifest.load(run / "manifest.json").status == "interrupted"  # stopped after a checkpoint
        assert training_pid(run) is None
    assert sorted((runs / "stop-130").glob("*-s0")) == started[130]  # the queued run was cancelled, never started


@pytest.mark.parametrize("folder, problem", [("hidden", "does not see"), ("ro", "cannot write")])
def test_a_node_that_cannot_use_the_run_folder_is_one_error_line(cluster, folder, problem):
    runs = cluster.base / folder
    code, out, err = cluster.sweep(REPO / "experiments" / "fig6-ci.toml", runs)
    assert code == 2, out + err
    lines = own_lines(err)
    assert len(lines) == 1 and lines[0].startswith("error: Ray node 127.0.0.1 (") and problem in lines[0], err
    assert str(runs / "fig6-ci") in lines[0]
    assert not list((runs / "fig6-ci").glob("*-s*"))  # no run started


def test_a_multi_seed_pipeline_bench_runs_one_task_per_seed(cluster, tmp_path):
    pipeline = tmp_path / "pipe.toml"
    pipeline.write_text('preset = "smoke"\nepochs = 2\ntorch_threads = 1\n[env]\nthreads = 1\n[pipeline]\n'
                        f'run_dir = "{cluster.base / "shared" / "pipe"}"\nstages = ["train"]\n')
    proc = cluster.agile("bench", "pipeline", str(pipeline), "--seed", "1", "--seed", "2", "--ray-address", ADDRESS)
    out, err = proc.communicate(timeout=240)
    assert proc.returncode == 0, out + err
    for seed in (1, 2):
        run = cluster.base / "shared" / f"bench-pipe-s{seed}"
        assert f"seed {seed}: {run}: finished" in out
        assert json.loads((run / "bench-pipeline.json").read_text())["seed"] == seed
        assert RunManifest.load(run / "manifest.json").seed == seed
    assert "targets met on every seed" in out
