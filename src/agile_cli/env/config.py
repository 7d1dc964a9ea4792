"""Environment configuration (pydantic). Every number the environment uses lives here.

Unknown keys are rejected (`extra="forbid"`), ranges must satisfy low <= high, counts must
be positive; pydantic's error names the offending field, e.g. `randomization.friction.range`.
Defaults follow the paper where it gives a figure and legged_gym's A1 task elsewhere.
"""

from __future__ import annotations

import os
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, PositiveFloat, PositiveInt, field_validator, model_validator

from agile_cli.choices import MOTORS, PRESETS
from agile_cli.env.observation import ObservationLayout, observation_layout
from agile_cli.env.terrain import GRADED_TERRAINS, parse_terrain
from agile_cli.robot.a1 import PHYSICS_DT

Range = tuple[float, float]


class Strict(BaseModel):
    # an unknown key is a typo, and inf / nan are never a setting (ppo.learning_rate=inf)
    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _partial_tables_keep_the_fields_defaults(cls, data: Any) -> Any:
        """A sub-table given in part keeps the rest of its field's default, not its class's:
        `--set env.randomization.latency.enabled=true` keeps latency's 0-20 ms range (it used
        to get RandomItem's (0, 0), and no latency, without a word)."""
        if not isinstance(data, dict):
            return data
        data = dict(data)
        for name, field in cls.model_fields.items():
            if isinstance(data.get(name), dict) and isinstance(field.default, BaseModel):
                # only what the field's default sets beyond its class's defaults (a RandomItem's range)
                data[name] = {**field.default.model_dump(exclude_defaults=True), **data[name]}
        return data


def _check_range(value: Range) -> Range:
    low, high = value
    if low > high:
        raise ValueError(f"range low {low} is greater than high {high}")
    return value


class CommandConfig(Strict):
    """Velocity commands, drawn uniformly at every reset (paper)."""

    vx: Range = (-2.0, 2.0)
    vy: Range = (-2.0, 2.0)
    wz: Range = (-3.14, 3.14)
    resample_interval_s: Annotated[float, Field(ge=0.0)] = 0.0  # 0: only at reset, as in the paper
    side_deadband: Annotated[float, Field(ge=0.0)] = 0.0  # |vy| <= deadband counts as side "none"
    # Share of the drawn commands near the box's corners: each axis within `corner_band` of its
    # range's width from an end picked at random, all three at once (band 0.25 of -2..2 m/s:
    # |vx| >= 1). Uniform draws put (2 x 0.25)^3 = 1 in 8 there, and there the command grid's
    # cells fell (fast sidestep with a fast turn). 0: uniform only, the paper's.
    corner_share: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0
    corner_band: Annotated[float, Field(gt=0.0, le=1.0)] = 0.25
    # Growing command ranges (legged_gym's command curriculum): commands are drawn from the ranges
    # scaled by a factor that starts at `scale_start` and grows by `scale_step` after an epoch whose
    # mean linear-velocity tracking term reaches `scale_threshold`, at most once per
    # command lifetime (resample interval, else episode length): robots still hold commands
    # of the old scale until then, so earlier growth would be judged on stale commands (measured:
    # without this wait the scale ran from 0.2 to 0.7 in 5 epochs and falls rose to 80%).
    # Off = the paper's protocol (full ranges from the start); the laptop preset turns it on.
    grow_ranges: bool = False
    scale_start: Annotated[float, Field(gt=0.0, le=1.0)] = 0.2
    scale_step: Annotated[float, Field(gt=0.0, le=1.0)] = 0.1
    scale_threshold: Annotated[float, Field(gt=0.0, le=1.0)] = 0.5

    _ranges = field_validator("vx", "vy", "wz")(_check_range)


class ControlConfig(Strict):
    """Loose-neighbourhood drive mapping (paper S3): tau = kp (a*scale + theta0 - theta) - kd theta_dot."""

    kp: PositiveFloat = 40.0
    kd: Annotated[float, Field(ge=0.0)] = 1.0
    action_scale: PositiveFloat = 0.25
    substeps: PositiveInt = 4  # physics steps (5 ms) per policy step: 50 Hz control
    # The physics time step. The project's model is built with it; another robot description
    # (`EnvConfig.robot`) brings its own, and `evaluation.suite.with_robot` sets both fields so
    # that the control rate stays the run's (e.g. 2 ms x 10 substeps = 50 Hz).
    physics_dt: PositiveFloat = PHYSICS_DT
    action_clip: PositiveFloat = 100.0
    # The motors (robot/a1.py, DriveGains.motor): "ideal" (the paper's simulation: full torque at
    # any speed) or "a1" (the A1 motor's torque-speed envelope, 33.5 N*m at rest to 0 at 21 rad/s).
    motor: Literal[MOTORS] = "ideal"
    # Control latency: the new joint targets reach the motors this long after the step starts
    # (the previous targets act until then): a whole number of physics steps (5 ms: 0, 5, .. 20 ms;
    # anything else is refused, not rounded), at most one control step.
    # Randomized per environment by `randomization.latency` when that is on.
    latency_s: Annotated[float, Field(ge=0.0)] = 0.0
    # What the "last action" observation (Table S1) and the smoothness penalty r_ar see.
    # "sampled": the action the policy sampled and the motors received (legged_gym's
    # convention, the Isaac Gym code base the paper trained with, ref. 43). "mean": the
    # Gaussian's mean, a literal reading of "the policy network output at the last moment".
    # Measured (600 s of `agile train`, same env): with "mean" the policy cannot see the
    # exploration noise it applied, and tracking is 2-3x worse: omnidirectional |v_xy - c_xy|
    # 0.47 / 0.28 m/s (seeds 0 / 1) against 0.18 / 0.13 with "sampled", falls 8.2% / 3.1%
    # against 0.8% / 1.6%. At deployment (deterministic) the two are the same.
    last_action: Literal["sampled", "mean"] = "sampled"


class RewardConfig(Strict):
    """Weights of paper S2: r = r_lv + 0.5 r_az + 3 r_lvp + 0.05 r_azp + r_g + 5e-4 r_tau + 0.25 r_collide + 0.1 r_ar."""

    lin_vel: float = 1.0
    ang_vel_z: float = 0.5
    lin_vel_z: float = 3.0
    ang_vel_xy: float = 0.05
    orientation: float = 1.0
    torque: float = 5e-4
    collision: float = 0.25
    action_rate: float = 0.1
    tracking_sigma: PositiveFloat = 3.0  # the 3 in exp(-3 ...)
    # Clip the total per-step reward at 0 (legged_gym's `only_positive_rewards`, the default of
    # the Isaac Gym code base the paper trained with). Without it the paper's penalties outweigh
    # the tracking terms early in training and falling early becomes the best policy: PPO learns
    # to terminate (measured: episode length collapsed to 15 steps by epoch 45). Terms are logged unclipped.
    only_positive: bool = True


class RandomItem(Strict):
    enabled: bool = True
    range: Range = (0.0, 0.0)
    # "log_uniform": uniform in log(value), for a quantity whose plausible values span decades
    # (joint damping 0.05-2.5: as many draws below 0.35 as above)
    distribution: Literal["uniform", "log_uniform"] = "uniform"

    _range = field_validator("range")(_check_range)

    @model_validator(mode="after")
    def _log_needs_positive(self) -> "RandomItem":
        if self.distribution == "log_uniform" and self.range[0] <= 0:
            raise ValueError(f"range: a log_uniform range must start above 0, got {self.range[0]:g}")
        return self

    def sample(self, rng: np.random.Generator, size) -> np.ndarray:
        lo, hi = self.range
        if self.distribution == "log_uniform":
            return np.exp(rng.uniform(np.log(lo), np.log(hi), size=size))
        return rng.uniform(lo, hi, size=size)


def _item(low: float, high: float, enabled: bool = True) -> RandomItem:
    return RandomItem(enabled=enabled, range=(low, high))


class ObsNoise(Strict):
    enabled: bool = True
    base_lin_vel: Annotated[float, Field(ge=0)] = 0.1
    base_ang_vel: Annotated[float, Field(ge=0)] = 0.2
    gravity: Annotated[float, Field(ge=0)] = 0.05
    joint_pos: Annotated[float, Field(ge=0)] = 0.01
    joint_vel: Annotated[float, Field(ge=0)] = 1.5


class PushConfig(Strict):
    """Random pushes (legged_gym's): every `interval_s` of simulated time each robot's trunk
    gets a random horizontal velocity change. Each environment keeps its own push clock,
    started at a random phase and not reset with the episode, so with an interval as long as
    the episode every episode still gets a push, at a random moment."""

    enabled: bool = True
    interval_s: PositiveFloat = 15.0
    max_velocity: Annotated[float, Field(ge=0)] = 1.0  # m/s added to the trunk's horizontal velocity


class RandomizationConfig(Strict):
    """Domain randomization: switch all of it with `enabled`, or each item on its own.

    Model parameters are drawn once per environment when the batch is built.
    """

    enabled: bool = True
    friction: RandomItem = _item(0.5, 1.25)  # ground friction coefficient
    added_mass: RandomItem = _item(-1.0, 1.0)  # kg on the trunk
    com_shift: RandomItem = _item(-0.02, 0.02)  # m, trunk COM x and y
    motor_strength: RandomItem = _item(0.9, 1.1)  # scale of kp and kd
    joint_friction: RandomItem = _item(0.0, 0.05)  # N*m friction loss per joint
    joint_damping: RandomItem = _item(0.05, 0.2)  # N*m*s/rad passive damping per joint
    # kg*m^2 reflected rotor inertia per joint (the model's 0.01 is the nominal)
    armature: RandomItem = _item(0.005, 0.02, enabled=False)
    # scale of each leg link's mass and inertia (the body each joint moves; the trunk's is `added_mass`)
    link_mass: RandomItem = _item(0.9, 1.1, enabled=False)
    # N*m*s/rad torque-speed slope of each env's motors (robot/a1.py, BACK_EMF_DAMPING = 1.595
    # for the A1 motor, 0 for the ideal one): replaces control.motor's while on. Every env's
    # model then carries the A1 motor's back-EMF actuators and net-torque clamp.
    motor_back_emf: RandomItem = _item(0.0, 1.595, enabled=False)
    # s of control latency per environment (replaces control.latency_s), drawn as a whole number
    # of physics steps, uniformly among those in the range (bounds: whole steps too; 0-20 ms at
    # 5 ms: 0, 5, 10, 15 or 20 ms, each 1/5). Off by default: the
    # default preset's protocol is unchanged until a training with it is measured (issue 21).
    latency: RandomItem = _item(0.0, 0.02, enabled=False)
    action_noise: Annotated[float, Field(ge=0)] = 0.02  # std of Gaussian noise on the action output
    obs_noise: ObsNoise = ObsNoise()
    push: PushConfig = PushConfig()

    def active(self, item: str) -> bool:
        return self.enabled and getattr(self, item).enabled

    @model_validator(mode="after")
    def _physical_ranges(self) -> "RandomizationConfig":
        # a negative damping, armature, friction, latency or slope is no hardware; a scale or a
        # friction coefficient of 0 none either (a negative one makes MuJoCo's model unstable)
        for item in ("joint_damping", "joint_friction", "armature", "motor_back_emf", "latency"):
            if getattr(self, item).range[0] < 0:
                raise ValueError(f"{item}.range: must not go below 0, got {getattr(self, item).range[0]:g}")
        for item in ("friction", "motor_strength", "link_mass"):
            if getattr(self, item).range[0] <= 0:
                raise ValueError(f"{item}.range: must stay above 0, got {getattr(self, item).range[0]:g}")
        return self


class TerminationConfig(Strict):
    """An episode ends early when the trunk or a hip touches the ground, or the body tilts
    past `max_tilt_deg` from upright (a flip)."""

    trunk_contact: bool = True
    max_tilt_deg: Annotated[float, Field(gt=0, le=180)] = 90.0


# Levels per terrain: at most 10 (legged_gym's count), as each level of each terrain is a model
# of its own and a rollout call per control step
LevelCount = Annotated[int, Field(ge=1, le=10)]


def ungradable(terrains: tuple[str, ...], levels: int) -> list[str]:
    """The terrains that cannot have `levels` levels: none with one level (every terrain at its
    full difficulty: a mixed batch, which any terrain can join), else those not graded."""
    return [] if levels == 1 else [t for t in terrains if t not in GRADED_TERRAINS]


class TerrainLevels(Strict):
    """Mixed terrains in one batch, with a difficulty level per robot (legged_gym's terrain
    levels), instead of the whole batch moving from one terrain to the next (Fig. 5C).

    Robot i walks the terrain `terrains[i % len(terrains)]` at level k of `levels`: the
    graded ground "slopes:<15 (k+1)/levels>" or "steps:<0.05 (k+1)/levels>" (the paper's
    15 deg and 5 cm at the top level; `env.terrain.level_terrain`), each the map of
    `EnvConfig.terrain_seed` with its angles or rises scaled.
    When an episode ends, a robot that fell goes one level down; one that ran out its time
    with a mean linear-velocity tracking term (r_lv) of at least `promote_tracking` goes one
    up, and from the top level to a random level (legged_gym's rule against forgetting the
    easy ones). Every robot starts at level 0.
    legged_gym promotes on distance walked; here commands turn and resample within an episode,
    so the term that scores the command (r_lv) judges instead: a robot standing still is
    promoted only if standing was its command (tests/env/test_terrain_levels.py).
    With `levels = 1` there is nothing to grade: every robot walks its terrain as it is, which
    may then be any terrain (cobbles too), a mixed batch that keeps every terrain in view."""

    terrains: tuple[str, ...] = ("slopes", "steps")
    levels: LevelCount = 4
    promote_tracking: Annotated[float, Field(gt=0.0, le=1.0)] = 0.5

    @field_validator("terrains")
    @classmethod
    def _some_terrains(cls, terrains: tuple[str, ...]) -> tuple[str, ...]:
        if not terrains:
            raise ValueError("needs at least one terrain")
        for name in terrains:
            parse_terrain(name)  # ValueError naming the problem
        return terrains

    @model_validator(mode="after")
    def _graded_terrains(self) -> "TerrainLevels":
        if ungraded := ungradable(self.terrains, self.levels):
            raise ValueError(f"terrain {ungraded[0]!r} has no levels; choose from {', '.join(GRADED_TERRAINS)} "
                             "(or levels = 1: every terrain at its full difficulty, mixed)")
        return self


class ObservationConfig(Strict):
    """What the policy sees beyond Table S1's 48 values (env/observation.py: `observation_layout`)."""

    # Time constant (s) of a low-pass filter of the tracking error as the policy observes it
    # (command - observed vx, vy, wz; observation noise included, as a robot's estimate has it),
    # appended as the 3-value block "tracking_error_lowpass"; 0: off, Table S1's layout. A
    # feed-forward policy sees only the present error, so it can correct a steady speed offset
    # on dynamics it did not expect only in proportion (measured: it keeps 10% at 2 m/s on the
    # second description); the filtered error lets it act on the error's history, as a PI loop
    # does on its integral. Off in every preset: on seed 4's train stage it took the offsets
    # away in sample and on the A1 motor, but cost falls on the second description (with 2 s
    # all fell at 0.5 m/s) and in training (issue 32; docs/measurements.md, "The transfer's
    # flat error"). Clipped (below, 0.3), the falls went and the offsets stayed small on seeds
    # 3 and 4's train stages ("The filtered error, clipped"); still off until a pipeline with
    # it is measured on the three seeds.
    tracking_error_lowpass_s: Annotated[float, Field(ge=0.0)] = 0.0
    # A bound on each component of the filtered error (m/s for vx, vy; rad/s for wz), applied
    # after every update: the filter then holds a steady offset (the second description's is
    # ~0.25 m/s at 2 m/s) but not the large transient errors of a new command, a push or a
    # stumble, which would otherwise wind it up like an unbounded integrator. None: unbounded.
    tracking_error_lowpass_clip: PositiveFloat | None = None

    @model_validator(mode="after")
    def _a_clip_needs_its_filter(self) -> "ObservationConfig":
        if self.tracking_error_lowpass_clip is not None and self.tracking_error_lowpass_s == 0:
            raise ValueError("tracking_error_lowpass_clip: bounds the filtered tracking error, which is off "
                             "(tracking_error_lowpass_s = 0); set a time constant or leave the clip out")
        return self


class EnvConfig(Strict):
    num_envs: PositiveInt = 256
    terrain: str = "flat"
    terrain_seed: int = 0
    # None: every robot on `terrain`; else mixed terrains with a level per robot (then
    # `terrain` only names the batch in logs)
    terrain_levels: TerrainLevels | None = None
    episode_length_s: PositiveFloat = 15.0
    # Start the first episodes at random points of their time budget (rsl_rl's
    # init_at_random_ep_len) so time-outs are spread over epochs instead of arriving together.
    random_initial_episode_step: bool = True
    threads: PositiveInt = Field(default_factory=lambda: os.cpu_count() or 1)
    symmetric_model: bool = False  # the exactly mirror-symmetric mass distribution
    # An MJCF file of another A1 description to simulate instead of the project's model
    # (`agile evaluate RUN --robot FILE.xml`; robot/description.py says what is kept from it).
    robot: str | None = None
    commands: CommandConfig = CommandConfig()
    observation: ObservationConfig = ObservationConfig()
    control: ControlConfig = ControlConfig()
    reward: RewardConfig = RewardConfig()
    randomization: RandomizationConfig = RandomizationConfig()
    termination: TerminationConfig = TerminationConfig()
    divergence_velocity: PositiveFloat = 100.0  # |qvel| beyond this counts as a diverged simulation

    @field_validator("terrain")
    @classmethod
    def _known_terrain(cls, name: str) -> str:
        parse_terrain(name)  # ValueError naming the problem
        return name

    @model_validator(mode="after")
    def _episode_fits(self) -> "EnvConfig":
        if self.episode_length_s < self.control_dt:
            raise ValueError(f"episode_length_s {self.episode_length_s} is shorter than one control step")
        longest = max(self.control.latency_s, self.randomization.latency.range[1] if self.randomization.latency.enabled else 0.0)
        if longest > self.control_dt + 1e-9:
            raise ValueError(f"control.latency_s / randomization.latency: {longest:g} s is longer than one control step "
                             f"({self.control_dt:g} s)")
        latency = self.randomization.latency
        for field, value in (("control.latency_s", self.control.latency_s),
                             *(("randomization.latency.range", bound) for bound in latency.range if latency.enabled)):
            self._check_whole_physics_steps(field, value)
        if latency.enabled and latency.distribution != "uniform":
            raise ValueError("randomization.latency.distribution: latency is drawn uniformly over whole physics steps; "
                             "use \"uniform\"")
        return self

    def _check_whole_physics_steps(self, field: str, seconds: float) -> None:
        """A latency acts in whole physics steps: one that is not is refused, never rounded
        (2 ms used to run as 0 ms and 12 ms as 10 ms under the name the user gave)."""
        dt = self.control.physics_dt
        steps = seconds / dt
        if abs(steps - round(steps)) > 1e-6:
            choices = ", ".join(f"{k * dt * 1000:g}" for k in range(self.control.substeps + 1))
            raise ValueError(f"{field}: {seconds * 1000:g} ms is not a whole number of physics steps of "
                             f"{dt * 1000:g} ms (at this control rate: {choices} ms)")

    @property
    def control_dt(self) -> float:
        return self.control.physics_dt * self.control.substeps

    @property
    def max_episode_steps(self) -> int:
        return int(round(self.episode_length_s / self.control_dt))

    @property
    def obs_layout(self) -> ObservationLayout:
        """The policy's observation layout under this config (Table S1's, or with the
        filtered tracking error appended)."""
        return observation_layout(tracking_error_lowpass=self.observation.tracking_error_lowpass_s > 0)

    @property
    def tracking_error_lowpass_gain(self) -> float:
        """The filtered tracking error's gain per control step, g = 1 - exp(-dt / tau) (0: off)."""
        tau = self.observation.tracking_error_lowpass_s
        return float(1.0 - np.exp(-self.control_dt / tau)) if tau > 0 else 0.0

    def nominal(self, num_envs: int, terrain: str = "flat", duration_s: float = 10.0) -> "EnvConfig":
        """This config as every evaluation runs it: the nominal model (randomization off), no
        command resampling, `num_envs` robots on `terrain` (no terrain levels), one episode
        longer than `duration_s`."""
        cfg = self.model_copy(deep=True)
        cfg.num_envs = num_envs
        cfg.terrain = terrain
        cfg.terrain_levels = None  # one ground: an experiment names its terrain
        cfg.episode_length_s = duration_s + 1.0
        cfg.randomization.enabled = False
        cfg.random_initial_episode_step = False
        cfg.commands.resample_interval_s = 0.0
        return cfg


Preset = Literal[PRESETS]
