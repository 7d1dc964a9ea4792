"""N independent A1 simulations stepped together in MuJoCo's C++ thread pool.

`A1Batch` owns the physics states of all environments as one numpy array and advances
them with `mujoco.rollout.Rollout` (persistent threads, GIL released): one call runs the
`substeps` physics steps of a control step for every environment, with the drive mapping
evaluated by the actuators at each physics step. Everything around that call is
vectorized numpy over the batch; the only per-environment Python loop is building the
randomized model copies once, at construction.

One control step:
  1. action (+ optional Gaussian action noise) -> ctrl = theta0 + scale * action
  2. pushes (scheduled per environment) change the trunk velocity in the state array
  3. rollout: `substeps` physics steps for all environments
  4. observation, reward terms, termination / truncation from the final state and the
     per-substep sensors (torques, contacts)
Resets are explicit (`reset(mask)`), so a TorchRL collector can read the terminal
observation before the environment starts its next episode.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import mujoco.rollout
import numpy as np

from agile_cli.env import core
from agile_cli.env.build import available_memory_bytes, build_robot_model, check_batch_fits, check_model_copies_fit
from agile_cli.env.commands import curriculum_grows, draw_commands, grown_scale
from agile_cli.env.config import EnvConfig
from agile_cli.env.core import REWARD_TERMS, STATE_QPOS, STATE_QVEL, STATE_SIZE
from agile_cli.env.observation import OBS_LAYOUT, OBS_SIZE
from agile_cli.env.randomization import Randomization, latency_substeps
from agile_cli.env.seeding import rng as seeded_rng
from agile_cli.env.terrain import ground_height, make_ground, wrap_xy
from agile_cli.env.terrain_levels import ground_names, level_shares, next_levels
from agile_cli.robot import a1
from agile_cli.robot.layout import NUM_JOINTS

S = a1.SENSOR_SLICES
LIN_VEL_TERM = REWARD_TERMS.index("lin_vel")  # r_lv's column of the episode's term sums (terrain levels)


@dataclass
class StepResult:
    obs: np.ndarray  # (N, layout size: 48, or 51 with the filtered tracking error), what the policy sees (noise included)
    reward: np.ndarray  # (N,)
    terms: dict[str, np.ndarray]  # unweighted reward terms, (N,) each
    terminated: np.ndarray  # (N,) bool: fell (or diverged); no bootstrapping
    truncated: np.ndarray  # (N,) bool: time limit reached; bootstrap from obs
    info: dict[str, np.ndarray] = field(default_factory=dict)


class A1Batch:
    """The batched A1 environment in numpy. See the module docstring."""

    def __init__(self, cfg: EnvConfig, seed: int = 0, *, external_forces: bool = False, leg_distances: bool = False):
        """external_forces=True lets evaluations push or pull the trunk: `self.trunk_force`
        (N, 3, world frame, newtons) is applied at the trunk COM during every physics step.
        leg_distances=True adds the leg-leg distance sensors (`leg_distances()`), for evaluations."""
        self.cfg = cfg
        self.num_envs = n = cfg.num_envs
        # The grounds (`terrain_levels.ground_names`); `env_ground` says which each env walks on.
        levels = cfg.terrain_levels
        self.grounds = [make_ground(name, cfg.terrain_seed) for name in ground_names(cfg)]
        self.ground = self.grounds[0]  # the ground, without terrain levels (which evaluations never use)
        self.ground_models = [build_robot_model(cfg, g, leg_distances) for g in self.grounds]
        self.model = self.ground_models[0]  # every ground's model has the same robot, sensors and state layout
        available = available_memory_bytes()
        check_batch_fits(self.model, cfg, available)  # before anything of size num_envs is allocated
        self.rng = seeded_rng(seed, "sim")
        self.env_terrain = np.arange(n) % (1 if levels is None else len(levels.terrains))
        self.env_level = np.zeros(n, dtype=np.int64)
        self._terminated = np.zeros(n, dtype=bool)  # how each env's last step ended, for its level at reset
        self.randomization: Randomization | None = None
        if cfg.randomization.enabled:
            check_model_copies_fit(max(self.ground_models, key=lambda m: m.nbuffer), cfg, available)
            self.randomization = Randomization(cfg, seeded_rng(seed, "randomization"))
        self._ground_model_array = np.empty(len(self.ground_models), dtype=object)  # to index by ground
        self._ground_model_array[:] = self.ground_models
        self._models = np.empty(n, dtype=object)  # rollout takes one model per env (see `models`)
        self._set_grounds(np.arange(n))
        self.threads = min(cfg.threads, n)
        # MjData sized for each ground's model (rollout needs one per thread, of the models' size)
        self.ground_datas = [[mujoco.MjData(m) for _ in range(self.threads)] for m in self.ground_models]
        self.datas = self.ground_datas[0]
        self.pool = mujoco.rollout.Rollout(nthread=self.threads)
        self.default_joint_pos = a1.standing_joint_positions()
        self.substeps = cfg.control.substeps
        self.latency_substeps = latency_substeps(cfg, seed)  # (n,) physics steps before new targets act
        self.max_steps = cfg.max_episode_steps
        self.push_every = int(round(cfg.randomization.push.interval_s / cfg.control_dt))
        interval = cfg.commands.resample_interval_s
        self.resample_every = int(round(interval / cfg.control_dt)) if interval else 0

        # batch state
        self.command_scale = cfg.commands.scale_start if cfg.commands.grow_ranges else 1.0
        self.steps_since_scale_change = 0
        self.state = np.zeros((n, STATE_SIZE))
        self.command = np.zeros((n, 3))
        self.last_action = np.zeros((n, NUM_JOINTS))
        self.joint_targets = np.tile(self.default_joint_pos, (n, 1))  # the targets acting at the end of the last step
        self.episode_step = np.zeros(n, dtype=np.int64)
        self.episode_limit = np.full(n, self.max_steps, dtype=np.int64)  # time-out step of each episode
        self.episode_return = np.zeros(n)
        self.episode_terms = np.zeros((n, len(REWARD_TERMS)))
        self.episode_side = np.zeros(n, dtype=np.int8)
        # each env's push clock runs across episodes from a random phase (see PushConfig)
        self.push_clock = seeded_rng(seed, "push_clock").integers(0, max(self.push_every, 1), size=n)
        self.xy_offset = np.zeros((n, 2))  # wrapped-away displacement, for unwrapped positions
        self.layout = cfg.obs_layout
        self.obs = np.zeros((n, self.layout.size))
        self.tracking_error_lowpass = np.zeros((n, 3))  # the filter's state (EnvConfig.observation)
        self._lowpass_gain = cfg.tracking_error_lowpass_gain
        self._lowpass_clip = cfg.observation.tracking_error_lowpass_clip
        self.diverged_total = 0  # simulations reset after a blow-up, since construction
        self._pushed = np.zeros(n, dtype=bool)  # pushed during the current step
        # preallocated rollout buffers
        self._control_spec = mujoco.mjtState.mjSTATE_CTRL.value
        ncontrol = self.model.nu
        self.trunk_force = np.zeros((n, 3))
        if external_forces:
            self._control_spec |= mujoco.mjtState.mjSTATE_XFRC_APPLIED.value
            ncontrol += 6 * self.model.nbody
        self._ctrl = np.zeros((n, self.substeps, ncontrol))  # held over the substeps
        self._substep_index = np.arange(self.substeps)[None, :]
        trunk = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "trunk")
        self._trunk_xfrc = slice(self.model.nu + 6 * trunk, self.model.nu + 6 * trunk + 3)  # the trunk's force part
        self._out_state = np.zeros((n, self.substeps, STATE_SIZE))
        self._state_before = np.zeros((n, STATE_SIZE))
        self._out_sensor = np.zeros((n, self.substeps, self.model.nsensordata))
        self._warmstart = np.zeros((n, self.model.nv))
        self.reset(np.ones(n, dtype=bool))

    # ------------------------------------------------------------------ reset
    def reset(self, mask: np.ndarray) -> np.ndarray:
        """Start new episodes in the environments where mask is True; returns all observations."""
        idx = np.flatnonzero(mask)
        k = len(idx)
        if k:
            if self.cfg.terrain_levels is not None:
                self._update_levels(idx)
            rng = self.rng
            qpos = np.tile(a1.standing_qpos(self.model), (k, 1))
            xy = rng.uniform(-4.0, 4.0, size=(k, 2))
            yaw = rng.uniform(-np.pi, np.pi, size=k)
            qpos[:, 0:2] = xy
            qpos[:, 2] += self._spawn_height(idx, xy)
            qpos[:, 3] = np.cos(yaw / 2)
            qpos[:, 6] = np.sin(yaw / 2)
            qpos[:, 7:19] += rng.uniform(-0.1, 0.1, size=(k, NUM_JOINTS))
            self.state[idx] = 0.0
            self.state[idx, STATE_QPOS] = qpos
            self.xy_offset[idx] = 0.0
            self.command[idx] = self._draw_commands(k)
            self.episode_side[idx] = core.command_side(self.command[idx], self.cfg.commands.side_deadband)
            self.last_action[idx] = 0.0
            self.joint_targets[idx] = self.default_joint_pos
            self.episode_step[idx] = 0
            self.episode_limit[idx] = self.max_steps
            if k == self.num_envs and self.cfg.random_initial_episode_step:
                # a full reset (start of training): random shares of the time budget, so the
                # first time-outs do not all arrive in the same epoch
                self.episode_limit[:] = self.rng.integers(1, self.max_steps + 1, size=k)
            self.episode_return[idx] = 0.0
            self.episode_terms[idx] = 0.0
            self.tracking_error_lowpass[idx] = 0.0
            self.obs[idx] = self._observe(idx)
        return self.obs

    def _spawn_height(self, idx: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """The ground's height under each spawn point (k,), plus 5 cm on uneven ground."""
        height = np.zeros(len(idx))
        grounds = self.env_ground[idx]
        for g in np.unique(grounds):
            sel = grounds == g
            ground = self.grounds[g]
            height[sel] = ground_height(ground, xy[sel, 0], xy[sel, 1]) + (0.05 if ground.heights is not None else 0.0)
        return height

    @property
    def models(self) -> list[mujoco.MjModel]:
        """Each env's model (its ground's, with its randomization), in env order."""
        return self._models.tolist()

    # ------------------------------------------------------------------ terrain levels
    @property
    def env_ground(self) -> np.ndarray:
        """(N,) index into `self.grounds` of the ground each env walks on."""
        levels = 1 if self.cfg.terrain_levels is None else self.cfg.terrain_levels.levels
        return self.env_terrain * levels + self.env_level

    def _set_grounds(self, idx: np.ndarray) -> None:
        """Give the envs `idx` the model of their current ground (with their own randomization)."""
        grounds = self.env_ground[idx]
        if self.randomization is None:
            self._models[idx] = self._ground_model_array[grounds]
        else:  # a model copy per env: built once, then only for the envs that change ground
            for i, g in zip(idx.tolist(), grounds.tolist()):
                self._models[i] = self.randomization.model_for(self.ground_models[g], i)

    def _update_levels(self, idx: np.ndarray) -> None:
        """The level rule of `TerrainLevels` for the envs `idx` whose episode has ended."""
        levels = self.cfg.terrain_levels
        ended = idx[self.episode_step[idx] > 0]
        if not len(ended):
            return
        tracking = self.episode_terms[ended, LIN_VEL_TERM] / self.episode_step[ended]
        level = next_levels(levels, self.env_level[ended], self._terminated[ended], tracking, self.rng)
        changed = ended[level != self.env_level[ended]]
        self.env_level[ended] = level
        if len(changed):
            self._set_grounds(changed)

    def terrain_levels(self) -> dict[str, float]:
        """Mean level of the robots on each terrain, as a share of the top level (0: all on the
        easiest, 1: all on the paper's terrain); empty without terrain levels."""
        levels = self.cfg.terrain_levels
        return {} if levels is None else level_shares(levels, self.env_level, self.env_terrain)

    def set_command(self, command: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Override the commands (evaluation, impact tests); returns the updated observations."""
        sel = slice(None) if mask is None else np.asarray(mask)
        self.command[sel] = command
        self.episode_side[sel] = core.command_side(self.command[sel], self.cfg.commands.side_deadband)
        self.obs[sel, OBS_LAYOUT.slice("command")] = self.command[sel]
        return self.obs

    def _draw_commands(self, k: int) -> np.ndarray:
        return draw_commands(self.cfg.commands, self.rng, k, self.command_scale)

    def update_command_curriculum(self, lin_vel_tracking: float) -> float:
        """Grow the command ranges after a well-tracked epoch (see CommandConfig); returns the scale."""
        c = self.cfg.commands
        command_lifetime = self.resample_every or self.max_steps
        if curriculum_grows(c, self.command_scale, lin_vel_tracking, self.steps_since_scale_change, command_lifetime):
            self.command_scale = grown_scale(c, self.command_scale)
            self.steps_since_scale_change = 0
        return self.command_scale

    # ------------------------------------------------------------------ step
    def step(self, action: np.ndarray, policy_output: np.ndarray | None = None) -> StepResult:
        """Advance every environment by one control step.

        action: what drives the robot (the policy's sampled action during training).
        policy_output: what the "last action" observation and the smoothness penalty r_ar
        see, when it is not `action` (ControlConfig.last_action = "mean": the Gaussian's
        mean). Defaults to `action`."""
        cfg = self.cfg
        clip = cfg.control.action_clip
        action = np.clip(np.asarray(action, dtype=float), -clip, clip)
        output = action if policy_output is None else np.clip(np.asarray(policy_output, dtype=float), -clip, clip)
        applied = action
        if cfg.randomization.enabled and cfg.randomization.action_noise > 0:
            applied = action + self.rng.normal(0.0, cfg.randomization.action_noise, size=action.shape)
        targets = self.default_joint_pos + cfg.control.action_scale * applied
        # control latency: the previous targets act for the first `latency_substeps` physics steps
        late = self._substep_index < self.latency_substeps[:, None]
        self._ctrl[:, :, :NUM_JOINTS] = np.where(late[:, :, None], self.joint_targets[:, None, :], targets[:, None, :])
        self.joint_targets = targets
        if self._control_spec & mujoco.mjtState.mjSTATE_XFRC_APPLIED.value:
            self._ctrl[:, :, self._trunk_xfrc] = self.trunk_force[:, None, :]
        self._apply_pushes()
        self._state_before = self.state.copy()  # the control step's first physics state
        t_before = self._state_before[:, 0]

        self._rollout()
        final = self._out_state[:, -1]
        diverged = ~np.isfinite(final).all(axis=1) | (np.abs(final[:, STATE_QVEL]).max(axis=1) > cfg.divergence_velocity)
        # MuJoCo resets a simulation whose accelerations blow up (time jumps back): diverged too
        diverged |= final[:, 0] < t_before + 0.5 * cfg.control_dt
        self.state[:] = final
        if diverged.any():
            self.diverged_total += int(diverged.sum())
            self.state[diverged] = 0.0
            self.state[diverged, STATE_QPOS] = a1.standing_qpos(self.model)

        qpos, qvel = self.state[:, STATE_QPOS], self.state[:, STATE_QVEL]
        sensors = self._out_sensor
        body = core.body_frame_quantities(qpos, qvel)
        torques = np.abs(sensors[:, :, S["torque"]]).mean(axis=1)  # mean |tau| over the control step
        knee = (sensors[:, :, S["thigh_contact"]].max(axis=(1, 2)) > 0) | (sensors[:, :, S["calf_contact"]].max(axis=(1, 2)) > 0)
        terms = core.reward_terms(body, self.command, torques, knee, output, self.last_action, cfg.reward.tracking_sigma)
        reward = core.total_reward(terms, cfg.reward)

        fell = core.tilted_over(body["gravity"], cfg.termination.max_tilt_deg)
        if cfg.termination.trunk_contact:
            body_contact = np.concatenate([sensors[:, :, S["trunk_contact"]], sensors[:, :, S["hip_contact"]]], axis=2)
            fell |= body_contact.max(axis=(1, 2)) > 0
        terminated = fell | diverged
        reward = np.where(diverged, 0.0, reward)
        for name in terms:
            terms[name] = np.where(diverged, 0.0, terms[name])

        self._terminated = terminated
        self.episode_step += 1
        self.steps_since_scale_change += 1
        truncated = (self.episode_step >= self.episode_limit) & ~terminated
        side = core.command_side(self.command, cfg.commands.side_deadband)  # the command in force during the step
        tracking_error = np.abs(np.stack([body["lin_vel"][:, 0], body["lin_vel"][:, 1], body["ang_vel"][:, 2]], 1)
                                - self.command)  # true (noise-free) |vx - cx|, |vy - cy|, |wz - cwz|
        self.episode_return += reward
        self.episode_terms += np.stack([terms[k] for k in REWARD_TERMS], axis=1)
        self.last_action = output

        # periodic terrain: wrap horizontal positions (invisible to the observation)
        xy = self.state[:, 1:3]
        wrapped = wrap_xy(xy)
        self.xy_offset += xy - wrapped
        self.state[:, 1:3] = wrapped

        if self.resample_every:
            due = (self.episode_step % self.resample_every == 0) & ~(terminated | truncated)
            if due.any():
                self.command[due] = self._draw_commands(int(due.sum()))
                # the episode's side is the side of the command in force: a later fall counts there
                self.episode_side[due] = core.command_side(self.command[due], cfg.commands.side_deadband)
        self.obs = self._observe(None, body, advance_filter=True)
        info = {
            "fell": fell, "diverged": diverged, "knee_contact": knee, "side": side, "pushed": self._pushed.copy(),
            "tracking_error": tracking_error,
            # how each episode stands after this step: read them where the episode ended (done)
            "episode": {"command": self.command.copy(), "side": self.episode_side.copy(),
                        "length": self.episode_step.copy(), "return": self.episode_return.copy(),
                        "terms": self.episode_terms.copy()},
        }
        return StepResult(self.obs, reward, terms, terminated, truncated, info)

    def _rollout(self) -> None:
        """The control step's physics for every env: one pool call, or with several grounds one
        per ground (rollout's models must share their sizes, and a ground's geoms set them)."""
        if len(self.grounds) == 1:
            self.pool.rollout(
                self.models, self.datas, self.state, self._ctrl,
                nstep=self.substeps, control_spec=self._control_spec, initial_warmstart=self._warmstart,
                state=self._out_state, sensordata=self._out_sensor, skip_checks=True,
            )
            return
        grounds = self.env_ground
        for g, datas in enumerate(self.ground_datas):
            idx = np.flatnonzero(grounds == g)
            if not len(idx):
                continue
            out_state = np.empty((len(idx), self.substeps, STATE_SIZE))
            out_sensor = np.empty((len(idx), self.substeps, self.model.nsensordata))
            self.pool.rollout(
                self._models[idx].tolist(), datas, self.state[idx], self._ctrl[idx],
                nstep=self.substeps, control_spec=self._control_spec, initial_warmstart=self._warmstart[idx],
                state=out_state, sensordata=out_sensor, skip_checks=True,
            )
            self._out_state[idx], self._out_sensor[idx] = out_state, out_sensor

    def _apply_pushes(self) -> None:
        push = self.cfg.randomization.push
        if not (self.cfg.randomization.enabled and push.enabled and self.push_every > 0):
            self._pushed = np.zeros(self.num_envs, dtype=bool)
            return
        self.push_clock += 1
        due = self.push_clock >= self.push_every
        self._pushed = due
        if due.any():
            self.push_clock[due] = 0
            k = int(due.sum())
            self.state[due, STATE_QVEL.start : STATE_QVEL.start + 2] += self.rng.uniform(-push.max_velocity, push.max_velocity, size=(k, 2))

    def refresh_observation(self) -> np.ndarray:
        """Recompute every observation after the state was edited from outside (pushes, lifts);
        no time passes, so the tracking-error filter keeps its state."""
        self.obs = self._observe(None)
        return self.obs

    def _observe(self, idx: np.ndarray | None, body: dict[str, np.ndarray] | None = None,
                 advance_filter: bool = False) -> np.ndarray:
        """The observations of envs `idx` (None: all): Table S1's 48 values with their noise,
        then, where the config has it, the filtered tracking error, advanced by one control
        step with these observations if `advance_filter` (a step, not a reset or a refresh)."""
        sel = slice(None) if idx is None else idx
        qpos, qvel = self.state[sel, STATE_QPOS], self.state[sel, STATE_QVEL]
        if body is None:
            body = core.body_frame_quantities(qpos, qvel)
        obs = core.observation(body, self.command[sel], qpos[:, 7:19], qvel[:, 6:18], self.default_joint_pos, self.last_action[sel])
        noise = self.cfg.randomization.obs_noise
        if self.cfg.randomization.enabled and noise.enabled:
            scale = np.zeros(OBS_SIZE)
            for block in ("base_lin_vel", "base_ang_vel", "gravity", "joint_pos", "joint_vel"):
                scale[OBS_LAYOUT.slice(block)] = getattr(noise, block)
            obs = obs + self.rng.uniform(-1.0, 1.0, size=obs.shape) * scale
        if self.layout is OBS_LAYOUT:
            return obs
        if advance_filter:
            error = core.observed_tracking_error(obs, self.command[sel])
            updated = self.tracking_error_lowpass[sel] + self._lowpass_gain * (error - self.tracking_error_lowpass[sel])
            if self._lowpass_clip is not None:
                updated = np.clip(updated, -self._lowpass_clip, self._lowpass_clip)
            self.tracking_error_lowpass[sel] = updated
        return np.concatenate([obs, self.tracking_error_lowpass[sel]], axis=1)

    # ------------------------------------------------------------------ body state (evaluations)
    # What experiments read between steps (their edits: `env.state_edits`).
    @property
    def qpos(self) -> np.ndarray:
        """(N, 19) generalized positions (a view: trunk xyz wrapped into the terrain tile, quat, joints)."""
        return self.state[:, STATE_QPOS]

    @property
    def qvel(self) -> np.ndarray:
        """(N, 18) generalized velocities (a view: trunk linear world-frame, angular, joints)."""
        return self.state[:, STATE_QVEL]

    def trunk_yaw(self) -> np.ndarray:
        """(N,) heading of each trunk's forward axis, rad."""
        return core.yaw_of(self.qpos[:, 3:7])

    def sensors(self) -> np.ndarray:
        """(N, substeps, nsensordata): every physics step's sensor readings of the last
        control step (slices: `robot.a1.SENSOR_SLICES`). A view: copy it to keep it."""
        return self._out_sensor

    def physics_joint_vel(self) -> np.ndarray:
        """(N, substeps, 12) joint velocities at the start of every physics step of the last
        control step: the ones its torques (`sensors`, read at the start of each step) were computed at."""
        states = np.concatenate([self._state_before[:, None], self._out_state[:, :-1]], axis=1)
        return states[:, :, STATE_QVEL][:, :, 6:18]

    def leg_distances(self) -> np.ndarray:
        """(N, substeps, pairs) distances between the front and rear leg capsules of each
        side (`robot.a1.LEG_DISTANCE_PAIRS`) over the last control step; needs leg_distances=True."""
        if self.model.nsensordata < a1.LEG_DISTANCE_SLICE.stop:
            raise RuntimeError("leg distances need A1Batch(..., leg_distances=True)")
        return self._out_sensor[:, :, a1.LEG_DISTANCE_SLICE]

    def unwrapped_xy(self) -> np.ndarray:
        return self.state[:, 1:3] + self.xy_offset

    # Everything `state_dict` saves, named once: arrays (copied) and scalars.
    _STATE_ARRAYS = ("state", "command", "last_action", "episode_step", "episode_limit", "episode_return",
                     "episode_terms", "episode_side", "xy_offset", "obs", "push_clock", "joint_targets",
                     "env_level", "_terminated")
    _ADDED_LATER = ("joint_targets", "env_level", "_terminated")  # absent from older checkpoints: keep the fresh ones
    _STATE_SCALARS = ("diverged_total", "command_scale", "steps_since_scale_change")

    def state_dict(self) -> dict:
        """Everything needed to continue bit-identically (physics, commands, counters, RNG)."""
        return {**{k: getattr(self, k).copy() for k in self._STATE_ARRAYS},
                **{k: getattr(self, k) for k in self._STATE_SCALARS}, "rng": self.rng.bit_generator.state}

    def load_state_dict(self, d: dict) -> None:
        for key in self._STATE_ARRAYS:
            if key in self._ADDED_LATER and key not in d:  # e.g. from before latency: no target acted late
                continue
            getattr(self, key)[...] = np.asarray(d[key])
        for key in self._STATE_SCALARS:
            setattr(self, key, type(getattr(self, key))(d[key]))
        self.rng.bit_generator.state = d["rng"]
        if self.cfg.terrain_levels is not None:
            self._set_grounds(np.arange(self.num_envs))  # the levels reached: their grounds

    def close(self) -> None:
        self.pool.close()
