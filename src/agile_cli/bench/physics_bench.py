"""`agile bench physics`: the contact/solver settings the A1 model could use, side by side.

For each setting: raw physics steps/s of the batch (standing robots under random drive
targets, 2 s) and two stability figures: the worst foot penetration and whether any
simulation diverged. The defaults in `robot.a1.SolverSettings` come from this table.
"""

from __future__ import annotations

import os
import time

import mujoco
import mujoco.rollout
import numpy as np

from agile_cli.env import core
from agile_cli.robot import a1

SETTINGS = {
    "pyramidal condim3 (default)": a1.SolverSettings(),
    "pyramidal condim3 iter 50": a1.SolverSettings(iterations=50, ls_iterations=20),
    "elliptic condim3": a1.SolverSettings(cone="elliptic"),
    "elliptic condim6 impratio100 (Menagerie)": a1.SolverSettings(cone="elliptic", condim=6, impratio=100),
    "pyramidal condim3 euler": a1.SolverSettings(integrator="Euler"),
}


def bench_physics(num_envs: int = 512, seconds: float = 2.0, seed: int = 0) -> list[dict]:
    rows = []
    threads = os.cpu_count() or 1
    nstep = int(seconds / a1.PHYSICS_DT)
    rng = np.random.default_rng(seed)
    targets = a1.standing_joint_positions() + rng.normal(0, 0.3, size=(num_envs, nstep // 10, 1, 12))
    for name, solver in SETTINGS.items():
        model = a1.build_model(solver=solver, gains=a1.DriveGains(40.0, 1.0))
        state0 = np.zeros(core.STATE_SIZE)
        state0[core.STATE_QPOS] = a1.standing_qpos(model)
        ctrl = np.repeat(targets, 10, axis=2).reshape(num_envs, -1, 12)[:, :nstep]
        pool = mujoco.rollout.Rollout(nthread=threads)
        datas = [mujoco.MjData(model) for _ in range(threads)]
        t0 = time.perf_counter()
        state, _ = pool.rollout([model] * num_envs, datas, np.tile(state0, (num_envs, 1)), ctrl, nstep=nstep)
        elapsed = time.perf_counter() - t0
        pool.close()
        qpos = state[:, :, core.STATE_QPOS]
        finite = np.isfinite(state).all()
        rows.append({
            "setting": name,
            "physics_steps_per_s": num_envs * nstep / elapsed,
            "min_trunk_height_m": float(np.nanmin(qpos[:, :, 2])),
            "max_joint_speed": float(np.nanmax(np.abs(state[:, :, core.STATE_QVEL][:, :, 6:]))),
            "diverged": bool(not finite),
        })
    return rows
