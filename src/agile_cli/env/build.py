"""What a batch is built from, and refusing what cannot be built: the robot's model on a ground
(`build_robot_model`), the host-memory probe, and the checks that a batch's buffers and model
copies fit before anything of their size is allocated.
"""

from __future__ import annotations

from pathlib import Path

import mujoco

from agile_cli.errors import AgileError
from agile_cli.env.config import EnvConfig
from agile_cli.env.core import STATE_SIZE
from agile_cli.env.randomization import model_motor
from agile_cli.robot import a1
from agile_cli.robot.description import build_description_model


class EnvError(AgileError):
    """An env that cannot be built as configured."""


def available_memory_bytes() -> int | None:
    """Memory this process may still take: MemAvailable of /proc/meminfo, capped by the
    cgroup v2 limit (a container's memory.max - memory.current) where there is one; None
    where unknown (not Linux)."""
    def read(path: str) -> str | None:
        try:
            with open(path) as f:
                return f.read()
        except OSError:
            return None

    meminfo = read("/proc/meminfo")
    if meminfo is None:
        return None
    available = next((int(line.split()[1]) * 1024 for line in meminfo.splitlines() if line.startswith("MemAvailable:")),
                     None)
    limit, current = read("/sys/fs/cgroup/memory.max"), read("/sys/fs/cgroup/memory.current")
    if available is not None and limit and current and limit.strip().isdigit() and current.strip().isdigit():
        available = min(available, int(limit) - int(current))
    return available


def check_model_copies_fit(base: mujoco.MjModel, cfg: EnvConfig, available: int | None) -> None:
    """Refuse, before allocating them, per-environment model copies that the machine's
    memory cannot hold: the rough terrain's 10,000 stones make a 6 MB model, so 4096
    randomized copies need ~25 GB and the process would be killed mid-allocation."""
    need = cfg.num_envs * base.nbuffer
    if available is not None and need > available:
        raise EnvError(
            f"env.num_envs: {cfg.num_envs} randomized copies of the {cfg.terrain!r} model need {need / 1e9:.1f} GB, "
            f"{available / 1e9:.1f} GB is available; use fewer environments or another terrain")


def check_batch_fits(base: mujoco.MjModel, cfg: EnvConfig, available: int | None) -> None:
    """The same for the batch's own buffers (state, sensors and controls of every physics
    step), with or without randomization: an absurd robot count (an evaluation's
    --envs-per-command 1e9) is one error line, not an OOM kill."""
    per_env = 8 * (cfg.control.substeps * (base.nsensordata + STATE_SIZE + base.nu) + 4 * STATE_SIZE + 4 * cfg.obs_layout.size)
    need = cfg.num_envs * per_env
    if available is not None and need > available:
        raise EnvError(f"env.num_envs: {cfg.num_envs} simulated robots need {need / 1e9:.1f} GB of buffers, "
                       f"{available / 1e9:.1f} GB is available; use fewer robots")


def build_robot_model(cfg: EnvConfig, ground: a1.Ground, leg_distances: bool = False) -> mujoco.MjModel:
    """The project's A1 model, or the description of `cfg.robot`, on `ground` with the config's drive."""
    gains = a1.DriveGains(cfg.control.kp, cfg.control.kd, motor=model_motor(cfg))
    if cfg.robot is None:
        return a1.build_model(ground, gains=gains, symmetric=cfg.symmetric_model, leg_distance_sensors=leg_distances,
                              timestep=cfg.control.physics_dt)
    if cfg.symmetric_model:
        raise EnvError(f"robot: {cfg.robot}: the symmetric model is a variant of the project's model only")
    model = build_description_model(Path(cfg.robot), ground, gains=gains, leg_distance_sensors=leg_distances)
    if abs(model.opt.timestep - cfg.control.physics_dt) > 1e-12:
        raise EnvError(f"control.physics_dt: {cfg.control.physics_dt:g} s, but {cfg.robot} steps {model.opt.timestep:g} s")
    return model
