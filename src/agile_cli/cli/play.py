"""`agile play RUN`: drive the trained controller in the MuJoCo viewer with the keyboard.

Arrow keys: forward/back speed and yaw rate; , and . : lateral speed; space: stop.
Without a display the command says so and points to `agile evaluate RUN --video`.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from agile_cli.interrupts import interrupts_held

KEY_STEP = {"vx": 0.25, "vy": 0.25, "wz": 0.5}
# GLFW key codes used by mujoco.viewer's key callback
KEY_UP, KEY_DOWN, KEY_LEFT, KEY_RIGHT, KEY_SPACE, KEY_COMMA, KEY_PERIOD = 265, 264, 263, 262, 32, 44, 46


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def apply_key(command: np.ndarray, key: int) -> np.ndarray:
    """New (vx, vy, wz) command after a key press (pure, for tests)."""
    c = command.copy()
    if key == KEY_UP:
        c[0] += KEY_STEP["vx"]
    elif key == KEY_DOWN:
        c[0] -= KEY_STEP["vx"]
    elif key == KEY_LEFT:
        c[2] += KEY_STEP["wz"]
    elif key == KEY_RIGHT:
        c[2] -= KEY_STEP["wz"]
    elif key == KEY_COMMA:
        c[1] += KEY_STEP["vy"]
    elif key == KEY_PERIOD:
        c[1] -= KEY_STEP["vy"]
    elif key == KEY_SPACE:
        c[:] = 0.0
    return np.clip(c, [-2.0, -2.0, -3.14], [2.0, 2.0, 3.14])


def play(run_dir: Path, terrain: str = "flat") -> None:
    import mujoco
    import mujoco.viewer

    with interrupts_held():
        from agile_cli.env.batched import A1Batch
        from agile_cli.run.controller import load_controller

    controller = load_controller(run_dir)  # what the run deploys: the composite once the mirror stage is done
    source = f"the {controller.kind} controller ({controller.source})"
    sim = A1Batch(controller.cfg.env.nominal(1, terrain=terrain, duration_s=3600.0), seed=0)
    controller.reset(np.ones(1, dtype=bool))
    command = np.zeros(3)
    obs = sim.set_command(command[None])
    data = mujoco.MjData(sim.model)

    def on_key(key: int) -> None:
        nonlocal command
        command = apply_key(command, key)

    print(f"playing {source}: arrows = speed/yaw, , . = lateral, space = stop; close the window to quit")
    with mujoco.viewer.launch_passive(sim.model, data, key_callback=on_key) as viewer:
        while viewer.is_running():
            start = time.perf_counter()
            obs = sim.set_command(command[None])
            r = sim.step(controller.act(obs))
            obs = r.obs
            if r.terminated[0] or r.truncated[0]:
                obs = sim.reset(np.ones(1, dtype=bool))
                controller.reset(np.ones(1, dtype=bool))
            data.qpos[:] = sim.qpos[0]
            data.qvel[:] = sim.qvel[0]
            mujoco.mj_forward(sim.model, data)
            viewer.sync()
            time.sleep(max(0.0, sim.cfg.control_dt - (time.perf_counter() - start)))
