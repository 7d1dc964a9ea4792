"""Environment throughput against the raw MuJoCo limit of the same model, in one run.

Three numbers, same machine, same models, same thread count:
  env    `A1Batch.step` with a fixed random action sequence (everything the trainer's
         environment does: control, rollout, observation, reward, termination, resets)
  raw    the same physics only: one `Rollout` call over all substeps of all control
         steps, replaying the env's own control sequence open-loop from the same start
         (no Python between substeps, no observation or reward work)
  naive  one environment at a time in a Python loop (mj_step per substep, numpy
         observation per env), the way a first prototype would do it
"""

from __future__ import annotations

import os
import time

import mujoco
import numpy as np

from agile_cli.bench.machine import bench_machine
from agile_cli.env import core
from agile_cli.env.batched import A1Batch
from agile_cli.env.config import EnvConfig


def bench_env(num_envs: int = 2048, steps: int = 50, threads: int | None = None, naive_envs: int = 64,
              seed: int = 0, randomization: bool = True) -> dict:
    cfg = EnvConfig(num_envs=num_envs, threads=threads or os.cpu_count() or 1)
    cfg.randomization.enabled = randomization
    sim = A1Batch(cfg, seed)
    rng = np.random.default_rng(seed)
    actions = rng.normal(0.0, 0.5, size=(steps, num_envs, 12))
    for a in actions[:5]:  # warm-up: thread pool, caches
        r = sim.step(a)
        sim.reset(r.terminated | r.truncated)
    start_state = sim.state.copy()
    controls = np.empty((num_envs, steps * sim.substeps, sim._ctrl.shape[2]))

    t0 = time.perf_counter()
    for t in range(steps):
        r = sim.step(actions[t])
        sim.reset(r.terminated | r.truncated)
        controls[:, t * sim.substeps : (t + 1) * sim.substeps] = sim._ctrl
    env_time = time.perf_counter() - t0

    out_state = np.empty((num_envs, steps * sim.substeps, core.STATE_SIZE))
    out_sensor = np.empty((num_envs, steps * sim.substeps, sim.model.nsensordata))
    warm = np.zeros((num_envs, sim.model.nv))
    t0 = time.perf_counter()
    sim.pool.rollout(sim.models, sim.datas, start_state, controls, nstep=steps * sim.substeps,
                     initial_warmstart=warm, state=out_state, sensordata=out_sensor, skip_checks=True)
    raw_time = time.perf_counter() - t0

    naive = bench_naive(sim, min(naive_envs, num_envs), steps=max(steps // 5, 5))
    sim.close()
    env_sps = num_envs * steps / env_time
    raw_sps = num_envs * steps / raw_time
    return {
        "env_steps_per_s": env_sps,
        "raw_env_steps_per_s": raw_sps,
        "ratio": env_sps / raw_sps,
        "naive_env_steps_per_s": naive,
        "envs": num_envs,
        "threads": sim.threads,
        "steps": steps,
        "physics_steps_per_s_raw": raw_sps * sim.substeps,
        "machine": bench_machine(),
    }


def bench_naive(sim: A1Batch, n: int, steps: int) -> float:
    """One environment at a time, pure Python orchestration (single thread)."""
    model = sim.model
    datas = [mujoco.MjData(model) for _ in range(n)]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    for i, d in enumerate(datas):
        mujoco.mj_setState(model, d, sim.state[i], spec)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for _ in range(steps):
        for d in datas:
            d.ctrl[:] = sim.default_joint_pos + 0.25 * rng.normal(0.0, 0.5, size=12)
            for _ in range(sim.substeps):
                mujoco.mj_step(model, d)
            body = core.body_frame_quantities(d.qpos[None], d.qvel[None])
            core.observation(body, np.zeros((1, 3)), d.qpos[None, 7:19], d.qvel[None, 6:18],
                             sim.default_joint_pos, np.zeros((1, 12)))
    return n * steps / (time.perf_counter() - t0)
