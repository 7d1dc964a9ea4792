"""Training configuration: every hyperparameter in one place (pydantic, unknown keys rejected).

`TrainConfig` nests the environment's `EnvConfig`. Presets set the scale:
  smoke  a few seconds, for tests and CI
  small  the default: a 2-core laptop learns flat-ground walking in minutes
  paper  the paper's scale: 4096 envs x 24 steps = 98,304 samples per epoch (Table S3)
A TOML file (`--config`) and `--set section.key=value` overrides are applied on top of a
preset, in that order.
"""

from __future__ import annotations

import logging
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, NonNegativeInt, PositiveFloat, PositiveInt, ValidationError, field_validator, model_validator

from agile_cli.choices import PRESETS as PRESET_NAMES
from agile_cli.choices import SYMMETRY_MODES, TRAINING_TERRAINS
from agile_cli.env.config import EnvConfig, LevelCount, Strict, ungradable
from agile_cli.env.terrain import GRADED_TERRAINS, MIX_SEPARATOR, mixed_terrains
from agile_cli.errors import AgileError

log = logging.getLogger(__name__)  # unconfigured, warnings reach stderr as bare lines


class PPOConfig(Strict):
    """PPO hyperparameters (Table S3 where the paper gives them, rsl_rl's defaults elsewhere)."""

    learning_rate: PositiveFloat = 3e-4  # start of the linear decay (Table S3)
    min_learning_rate: PositiveFloat = 1e-6  # floor of the decay (Table S3)
    desired_kl: PositiveFloat = 0.008  # KL-d threshold (Table S3)
    kl_factor: float = Field(1.5, gt=1.0)
    # What the KL-adaptive rule reads: "analytic", the exact KL of the diagonal Gaussians (rsl_rl's,
    # from the loss's own forward), or "sample", TorchRL's kl_approx, which reads 5-25% high and cut
    # the rate to ~1e-5 (omnidirectional error 0.215 vs 0.132 m/s; docs/measurements.md).
    kl_estimator: Literal["analytic", "sample"] = "analytic"
    clip: PositiveFloat = 0.2
    gamma: float = Field(0.99, gt=0, le=1)
    lam: float = Field(0.95, ge=0, le=1)
    learning_epochs: PositiveInt = 5  # passes over an epoch's samples per update (rsl_rl's num_learning_epochs)
    minibatches: PositiveInt = 4
    entropy_coef: float = Field(0.01, ge=0)
    value_coef: float = Field(1.0, ge=0)
    max_grad_norm: PositiveFloat = 1.0
    # "joint": one gradient norm over actor and critic; "per_network": each clipped alone
    # (rsl_rl). Within one seed's noise of each other (docs/measurements.md), so joint stays.
    clip_gradients: Literal["per_network", "joint"] = "joint"
    init_noise_std: PositiveFloat = 1.0
    normalize_advantage: bool = True


class NetworkConfig(Strict):
    hidden: tuple[PositiveInt, ...] = (512, 256, 128)  # Table S2
    # Training-time matmuls in bfloat16 (fp32 accumulation) through torch.autocast, for
    # collection and update alike so behaviour and updated policies agree. On CPUs with
    # AMX/AVX-512 bf16 the PPO update runs ~3x faster (measured: 0.124 s -> 0.041 s per
    # 6144-sample minibatch step, 2 threads). "auto" = on where oneDNN supports bf16;
    # resolved to true/false when the config is resolved, so the run records what it used.
    # Deterministic evaluation and exported controllers always run in float32.
    bf16: bool | Literal["auto"] = "auto"


class CurriculumConfig(Strict):
    """Fig. 5C: flat -> slopes -> steps, moving on after the mean reward per step has stayed
    above a threshold for `patience_epochs` consecutive epochs. The threshold is
    `reward_threshold` if set, else `relative_threshold` x the policy's mean reward over
    the last 10 epochs of the stage before (the paper: "after the robot reaches a stable
    reward"; an absolute number would depend on the reward scale of each preset)."""

    # graded steps allowed: "slopes:5", "steps:0.02"; in sequential mode an entry may be a mix,
    # "slopes+steps+cobbles": one batch of its n terrains (robot i on the (i mod n)-th, each as
    # written: the full difficulty unless graded), so a last entry can keep the earlier terrains
    # in view. The epoch budget and floor below count a mix as one entry.
    terrains: tuple[str, ...] = TRAINING_TERRAINS
    # "sequential": the batch moves terrain by terrain (Fig. 5C, the paper's protocol);
    # "levels": every curriculum terrain at once, a difficulty level per robot
    # (`env.config.TerrainLevels`, legged_gym's terrain levels) for the stage's whole budget
    mode: Literal["sequential", "levels"] = "sequential"
    levels: LevelCount = 4  # with mode "levels": levels per terrain, the top one the paper's; 1: mixed, ungraded
    reward_threshold: float | None = None
    relative_threshold: float = Field(0.8, gt=0)
    patience_epochs: PositiveInt = 20
    # A floor on the epochs spent on each terrain before moving on (0: none, the paper's rule).
    # With cobbles after steps the threshold was held on steps after 42 epochs (seed 3), and the
    # slopes and steps skills were lost; docs/measurements.md (issue 32).
    min_epochs_per_terrain: NonNegativeInt = 0
    epochs_per_terrain: PositiveInt = 300  # budget of `agile curriculum` per entry of `terrains`
    # The ground friction range the stage draws from (env.randomization.friction), None: the
    # train stage's. Wider than training's flat ground so that low friction is met where the
    # policy already walks (issue 32); the evaluation's tiles and slippery floor stay unseen.
    friction: tuple[float, float] | None = None
    # The share of commands drawn near the box's corners in this stage (env.commands.corner_share),
    # None: the train stage's. 0 in the small preset: corners in both stages lost steps and the
    # A1 motor's speed on seed 4, corners in the train stage only kept them (docs/measurements.md).
    corner_share: Annotated[float, Field(ge=0.0, le=1.0)] | None = None

    @field_validator("terrains")
    @classmethod
    def _known_terrains(cls, terrains: tuple[str, ...]) -> tuple[str, ...]:
        for name in terrains:
            mixed_terrains(name)  # ValueError naming the problem
        return terrains

    @property
    def stage_terrains(self) -> tuple[str, ...]:
        """The curriculum stage's terrains, in order: `terrains` without "flat" (the train
        stage's ground), or all of them if that leaves none."""
        return tuple(t for t in self.terrains if t != "flat") or self.terrains

    @property
    def walked_terrains(self) -> tuple[str, ...]:
        """Every terrain the stage's entries walk on, each once (a mix's parts too)."""
        return tuple(dict.fromkeys(t for entry in self.stage_terrains for t in mixed_terrains(entry)))

    @field_validator("friction")
    @classmethod
    def _friction_range(cls, friction: tuple[float, float] | None) -> tuple[float, float] | None:
        if friction is not None and not 0 < friction[0] <= friction[1]:
            raise ValueError(f"needs 0 < low <= high, got {friction[0]:g}, {friction[1]:g}")
        return friction

    @model_validator(mode="after")
    def _floor_within_budget(self) -> "CurriculumConfig":
        if self.min_epochs_per_terrain > self.epochs_per_terrain:
            raise ValueError(f"min_epochs_per_terrain ({self.min_epochs_per_terrain}) exceeds epochs_per_terrain "
                             f"({self.epochs_per_terrain}): the stage budget could end before the last terrain")
        return self

    @model_validator(mode="after")
    def _levels_mode_terrains(self) -> "CurriculumConfig":
        if self.mode != "levels":
            return self
        if mixes := [t for t in self.stage_terrains if MIX_SEPARATOR in t]:
            raise ValueError(f"mode \"levels\" mixes its terrains itself: name them one by one, not {mixes[0]!r}")
        if ungraded := ungradable(self.stage_terrains, self.levels):
            raise ValueError(f"mode \"levels\" grades {' and '.join(GRADED_TERRAINS)} only, not {', '.join(ungraded)} "
                             "(levels = 1 mixes any terrains at their full difficulty)")
        return self


class LogConfig(Strict):
    checkpoint_every: PositiveInt = 1  # epochs; every epoch makes resume cheap and exact
    keep_checkpoints: PositiveInt = 3
    mcap_chunk_bytes: PositiveInt = 512 * 1024
    tensorboard: bool = False  # scalars under <run>/tb/ (needs the `tensorboard` extra)


# Config keys renamed since runs were written with them (issue 33: one word, one meaning): an
# old run directory, config file or --set still loads, with one notice line per key.
RENAMED_KEYS: dict[str, str] = {
    "ppo.epochs": "ppo.learning_epochs",  # passes per update, not the training's epochs
    "env.commands.curriculum": "env.commands.grow_ranges",  # the command ranges' growth, not the terrain curriculum
    "env.commands.curriculum_start": "env.commands.scale_start",
    "env.commands.curriculum_step": "env.commands.scale_step",
    "env.commands.curriculum_threshold": "env.commands.scale_threshold",
}
_noticed: set[str] = set()


def rename_old_keys(data: dict) -> dict:
    """`data` with every key of RENAMED_KEYS under its new name (a notice on stderr, once per
    key and process); a key given under both names is refused, naming both."""
    out = deep_merge({}, data)
    for old, new in RENAMED_KEYS.items():
        *path, old_leaf = old.split(".")
        node = out
        for part in path:
            node = node.get(part) if isinstance(node, dict) else None
        if not isinstance(node, dict) or old_leaf not in node:
            continue
        new_leaf = new.rsplit(".", 1)[1]
        if new_leaf in node:
            raise ValueError(f"{old} and {new} both given: {old} is the old name of {new}; keep {new}")
        node[new_leaf] = node.pop(old_leaf)
        if old not in _noticed:
            _noticed.add(old)
            log.warning(f"notice: config key {old} is now {new}; read as {new}")
    return out


def _renamed(data: dict, source: str) -> dict:
    """One source's keys under their new names, before it is merged over the others (an old name
    on the command line then overrides the preset's new one)."""
    try:
        return rename_old_keys(data)
    except ValueError as e:
        raise ConfigError(f"{source}: {e}") from None


class TrainConfig(Strict):
    preset: Literal[PRESET_NAMES] = "small"
    seed: int = Field(0, ge=0, lt=2**63)  # numpy seeds are non-negative
    epochs: PositiveInt = 150  # training iterations (collect, then update): rsl_rl's iterations
    steps_per_env: PositiveInt = 24  # Table S3: 4096 x 24 = 98,304 per epoch
    torch_threads: PositiveInt = 2
    symmetry: Literal[SYMMETRY_MODES] = "none"
    symmetry_coef: float = Field(1.0, ge=0)
    env: EnvConfig = EnvConfig()
    ppo: PPOConfig = PPOConfig()
    network: NetworkConfig = NetworkConfig()
    curriculum: CurriculumConfig = CurriculumConfig()
    log: LogConfig = LogConfig()

    @model_validator(mode="before")
    @classmethod
    def _old_key_names(cls, data: Any) -> Any:
        return rename_old_keys(data) if isinstance(data, dict) else data

    @model_validator(mode="after")
    def _resolve_auto(self) -> "TrainConfig":
        if self.network.bf16 == "auto":
            self.network.bf16 = cpu_supports_bf16()
        return self

    @model_validator(mode="after")
    def _minibatches_split_the_epoch(self) -> "TrainConfig":
        # PPO uses every sample of an epoch: equal minibatches, no remainder dropped
        n, m = self.samples_per_epoch, self.ppo.minibatches
        if n % m:
            raise ValueError(f"ppo.minibatches: {m} minibatches do not split the {n:,} samples of an epoch "
                             f"(env.num_envs {self.env.num_envs} x steps_per_env {self.steps_per_env}) into "
                             f"equal parts; choose a divisor of {n}")
        return self

    @property
    def samples_per_epoch(self) -> int:
        return self.env.num_envs * self.steps_per_env


# The small preset's randomization of the hardware (issue 32): ranges real A1-class joints and
# motors have, so that the controller transfers to another description of the A1 and to the A1
# motor with latency (evaluation/transfer.py). The paper preset keeps Table S2's (env/config.py's
# defaults). Chosen on train-stage runs of seed 3 (docs/measurements.md, "Hardware randomization"):
# joint damping log-uniform 0.05-2.5 against uniform 0.05-2.5, everything else equal.
HARDWARE_RANDOMIZATION: dict[str, Any] = {
    # the joint's losses beyond the motor's back-EMF: from the training model's 0.1 to above the
    # 1-2 N*m*s/rad common MuJoCo A1 models write; log-uniform, as many draws below 0.35 as above
    # (uniform kept the second description better, 0.20 against 0.29 m/s omnidirectional, but
    # cost the training model 0.21 against 0.11 m/s and the A1 motor 0.34 against 0.13 m/s)
    "joint_damping": {"range": (0.05, 2.5), "distribution": "log_uniform"},
    "joint_friction": {"range": (0.0, 0.3)},  # N*m friction loss, to above common models' 0.2
    "armature": {"enabled": True, "range": (0.005, 0.02)},  # kg*m^2 reflected rotor inertia, nominal 0.01
    "link_mass": {"enabled": True, "range": (0.9, 1.1)},  # scale of each leg link's mass and inertia
    # N*m*s/rad torque-speed slope: the ideal motor (0, the paper's simulation) to the A1 motor (1.595)
    "motor_back_emf": {"enabled": True, "range": (0.0, 1.595)},
    "latency": {"enabled": True, "range": (0.0, 0.02)},  # s, whole physics steps 0-20 ms
}


PRESETS: dict[str, dict[str, Any]] = {
    "smoke": {
        "epochs": 3, "steps_per_env": 8,
        "env": {"num_envs": 32, "episode_length_s": 2.0},
        "ppo": {"learning_epochs": 2, "minibatches": 2},
        "network": {"hidden": [64, 64]},
    },
    "small": {
        "epochs": 350, "steps_per_env": 24,
        # a fifth of the train stage's commands near the box's corners (|vx|, |vy| >= 1 m/s and a
        # turn >= 1.57 rad/s), where seed 4's grid fell in 12 cells: 0 cells after it (seed 4,
        # whole pipeline; docs/measurements.md, "Where the grid falls"); the curriculum draws
        # uniformly (its corner_share below)
        "env": {"num_envs": 1024, "commands": {"grow_ranges": True, "resample_interval_s": 5.0, "corner_share": 0.2},
                "randomization": HARDWARE_RANDOMIZATION},
        # desired_kl 0.01 (rsl_rl's) instead of Table S3's 0.008: with 0.008 the rate collapsed to
        # ~1e-5 once the command ranges widened (mean omnidirectional error of seeds 0-2: 0.250 ->
        # 0.127 m/s with 0.01; docs/measurements.md).
        "ppo": {"learning_epochs": 5, "minibatches": 4, "desired_kl": 0.01},
        # 0.55, not 0.8: on slopes the flat policy's reward settles at ~0.6 of its flat reward, so
        # 0.8 was never held and the stage never reached steps (docs/measurements.md).
        "curriculum": {"relative_threshold": 0.55,
                       # cobbles after steps and lower ground friction: uneven and slippery ground
                       # where training can teach them; 200 epochs per terrain keep the stage's 600,
                       # at least 150 on each (steps got 42 without the floor, and its skill was lost)
                       "terrains": ("flat", "slopes", "steps", "cobbles"), "epochs_per_terrain": 200,
                       "min_epochs_per_terrain": 150,
                       "friction": (0.25, 1.25), "corner_share": 0.0},
    },
    "paper": {
        "epochs": 1500, "steps_per_env": 24,
        "env": {"num_envs": 4096},
        "ppo": {"learning_epochs": 5, "minibatches": 4},
    },
}


class ConfigError(AgileError, ValueError):
    """A configuration problem, with a message naming the field or file."""


def read_toml(path: Path, what: str = "config file", error: type[Exception] | None = None) -> dict:
    """Parse a TOML file; a missing, unreadable or malformed file raises `error` (default
    ConfigError) with a message naming the file."""
    error = error or ConfigError
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise error(f"{path}: a folder, not a {what}") from None
    except NotADirectoryError:
        raise error(f"{path}: {what} not found (a part of the path is a file)") from None
    except UnicodeDecodeError as e:
        raise error(f"{path}: not valid TOML: not UTF-8 text (byte {e.start})") from None
    except tomllib.TOMLDecodeError as e:
        raise error(f"{path}: not valid TOML: {e}") from None


def deep_merge(base: dict, update: dict) -> dict:
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def parse_override(text: str) -> dict:
    """'ppo.learning_rate=1e-4' -> {'ppo': {'learning_rate': 1e-4}} (value parsed as TOML)."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected section.key=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()  # bare words are strings: --set env.terrain=slopes
    out: dict = {}
    node = out
    parts = key.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value
    return out


def format_validation_error(err: ValidationError, source: str) -> str:
    lines = [f"invalid configuration ({source}):"]
    for e in err.errors():
        field = ".".join(str(p) for p in e["loc"])
        message = e["msg"].removeprefix("Value error, ")
        lines.append(f"  {field}: {message}" if field else f"  {message}")  # a model-level check names its fields
    return "\n".join(lines)


def resolve_config(
    preset: str = "small",
    config_file: Path | None = None,
    overrides: list[str] | tuple[str, ...] = (),
    seed: int | None = None,
) -> TrainConfig:
    """Preset, then the TOML file, then --set overrides, then --seed. Errors name the field."""
    if preset not in PRESETS:
        raise ConfigError(f"--preset: unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    data: dict = deep_merge({"preset": preset}, PRESETS[preset])
    source = f"preset {preset}"
    if config_file is not None:
        path = Path(config_file)
        file_data = read_toml(path)
        file_data.pop("pipeline", None)  # pipeline files may carry a [pipeline] table
        if "preset" in file_data:  # the file's preset replaces the command line's
            if file_data["preset"] not in PRESETS:
                raise ConfigError(f"{path}: preset: unknown preset {file_data['preset']!r}")
            data = deep_merge({"preset": file_data["preset"]}, PRESETS[file_data["preset"]])
        data = deep_merge(data, _renamed(file_data, str(path)))
        source = str(path)
    for text in overrides:
        data = deep_merge(data, _renamed(parse_override(text), f"--set {text}"))
        source += f" + --set {text}"
    if seed is not None:
        data["seed"] = seed
    if isinstance(data.get("env"), dict) and data["env"].get("terrain_levels") is not None:
        # one knob for one concept: the curriculum stage builds env.terrain_levels from these
        raise ConfigError(f"{source}: env.terrain_levels is not a setting: terrain levels are the curriculum "
                          "stage's, set with curriculum.mode = \"levels\" (and curriculum.levels, curriculum.terrains)")
    try:
        cfg = TrainConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, source)) from None
    return cfg


def cpu_supports_bf16() -> bool:
    import torch

    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False
