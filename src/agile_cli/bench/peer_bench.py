"""`agile bench peer`: rsl_rl's PPO and `agile train`, same env, same wall-clock budget.

The peer is rsl-rl-lib (optional extra `agile-cli[peer]`) with its own defaults (lr 1e-3
under its adaptive-KL schedule at 0.01, clipped value loss, entropy 0.01, 5 epochs x 4
minibatches, fp32, init std 1.0), the paper's network (512-256-128 ELU) and empirical
observation normalization. It drives this project's `A1Batch`, built from the same
config as `agile train`'s default preset, through `RslRlEnv`, a small VecEnv adapter:
the same simulator, rewards, termination, randomization and command curriculum.

Both learners then face the same evaluations on the nominal model: the quick forward
check (|vx error| and falls at 0.5 / 1 / 1.5 m/s), the omnidirectional experiment
(commands over the full training ranges, 8 s each) and the command grid (the worst of its
5 x 5 x 5 commands, from rest and from walking, at PEER_GRID's smaller size so that the
evaluation of a learner stays within ~60 s). They run one after the other in
this process, so the machine is the same and nothing else shares it. The output also
lists the PPO settings in which the two learners differ (`learner_differences`), read from
both configs, so a gap can be traced to a setting and ablated with `agile train --set`.
"""

from __future__ import annotations

import contextlib
import hashlib
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from agile_cli.bench.machine import bench_machine
from agile_cli.control.batched import PolicyController
from agile_cli.env.batched import A1Batch
from agile_cli.errors import AgileError
from agile_cli.evaluation.experiments import omnidirectional_tracking
from agile_cli.evaluation.experiments.tracking import command_grid
from agile_cli.evaluation.quick import quick_evaluate
from agile_cli.rl.config import TrainConfig, resolve_config

PEER = "rsl-rl-lib"
# The command grid of the evaluation suite with half its robots per cell (4 x 125 cells x 2 starts
# = 1,000 robots: 15 s with zero actions on 2 busy cores, the whole evaluation of a learner ~20 s;
# the suite's 8 per cell took 39-51 s, which with a walking policy would crowd the ~60 s)
PEER_GRID = {"envs_per_cell": 4}


class PeerMissing(AgileError):
    """rsl-rl-lib is not installed."""


def rsl_rl_config(cfg: TrainConfig) -> dict[str, Any]:
    """rsl_rl's OnPolicyRunner config: its PPO defaults, this project's network and batch."""
    hidden = list(cfg.network.hidden)
    model = {"class_name": "MLPModel", "hidden_dims": hidden, "activation": "elu", "obs_normalization": True}
    return {
        "num_steps_per_env": cfg.steps_per_env,
        "save_interval": 10**9,  # no checkpoints: log_dir is None
        "obs_groups": {"actor": ["policy"], "critic": ["policy"]},
        "actor": {**model, "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 1.0}},
        "critic": dict(model),
        "algorithm": {
            "class_name": "PPO", "num_learning_epochs": 5, "num_mini_batches": 4, "clip_param": 0.2,
            "gamma": 0.99, "lam": 0.95, "value_loss_coef": 1.0, "entropy_coef": 0.01, "learning_rate": 1e-3,
            "max_grad_norm": 1.0, "use_clipped_value_loss": True, "schedule": "adaptive", "desired_kl": 0.01,
        },
        "check_for_nan": True,
    }


# What rsl-rl-lib 5.5.1's PPO does without a setting for it (read in its algorithms/ppo.py).
RSL_RL_FIXED = {
    "kl_estimator": "analytic",  # get_kl_divergence of the old and new Gaussians
    "clip_gradients": "per_network",  # clip_grad_norm_ on the actor, then on the critic
    "advantage_normalization": "batch",  # normalize_advantage_per_mini_batch defaults to False
    "learning_rate_bounds": (1e-5, 1e-2),  # the adaptive rule's clamp
    "precision": "fp32",  # use_mixed_precision off by default
}


def learner_differences(cfg: TrainConfig) -> list[dict[str, Any]]:
    """The PPO settings in which the two learners differ: one row per setting, with the
    value of each. Read from `rsl_rl_config(cfg)` and `cfg.ppo`; what rsl_rl fixes in code
    comes from RSL_RL_FIXED."""
    p, alg = cfg.ppo, rsl_rl_config(cfg)["algorithm"]
    bf16 = cfg.network.bf16 is True
    rows = [
        ("learning rate", f"{alg['learning_rate']:g}, adaptive in [{RSL_RL_FIXED['learning_rate_bounds'][0]:g}, "
                          f"{RSL_RL_FIXED['learning_rate_bounds'][1]:g}]",
         f"{p.learning_rate:g} -> {p.min_learning_rate:g} linear ceiling, adaptive under it"),
        ("desired KL", f"{alg['desired_kl']:g}", f"{p.desired_kl:g}"),
        ("KL the rule reads", RSL_RL_FIXED["kl_estimator"], p.kl_estimator),
        ("gradient clipping", RSL_RL_FIXED["clip_gradients"], p.clip_gradients),
        ("value loss", "clipped" if alg["use_clipped_value_loss"] else "plain", "plain"),
        ("advantage normalization", RSL_RL_FIXED["advantage_normalization"],
         "minibatch" if p.normalize_advantage else "none"),
        ("matmul precision", RSL_RL_FIXED["precision"], "bf16" if bf16 else "fp32"),
        ("entropy coefficient", f"{alg['entropy_coef']:g}", f"{p.entropy_coef:g}"),
        ("epochs x minibatches", f"{alg['num_learning_epochs']} x {alg['num_mini_batches']}", f"{p.learning_epochs} x {p.minibatches}"),
    ]
    return [{"setting": name, "rsl_rl": theirs, "agile": ours} for name, theirs, ours in rows if theirs != ours]


class RslRlEnv:
    """`A1Batch` behind rsl_rl's VecEnv interface (observations in the group "policy").

    rsl_rl resets inside `step` (the returned observation of a finished environment is
    its next episode's first), bootstraps time-outs from `extras["time_outs"]`, and has no
    per-iteration hook, so the adapter applies the command curriculum itself once per
    `steps_per_env` steps, from the iteration's mean linear-velocity tracking term, as
    `agile train` does once per epoch.
    """

    def __init__(self, cfg: TrainConfig, seed: int):
        self.sim = A1Batch(cfg.env, seed)
        self.num_envs = cfg.env.num_envs
        self.num_actions = 12
        self.max_episode_length = self.sim.max_steps
        self.device = "cpu"
        self.cfg = cfg.env.model_dump(mode="json")
        self.steps_per_env = cfg.steps_per_env
        self._steps = 0
        self._lin_vel_term = 0.0

    @property
    def episode_length_buf(self) -> torch.Tensor:
        # A1Batch spreads the first time-outs itself (env.random_initial_episode_step), as
        # agile train has it; rsl_rl's own init_at_random_ep_len stays off
        return torch.from_numpy(self.sim.episode_step)

    def _obs(self, obs: np.ndarray):
        from tensordict import TensorDict

        return TensorDict({"policy": torch.as_tensor(obs, dtype=torch.float32)}, batch_size=[self.num_envs])

    def get_observations(self):
        return self._obs(self.sim.obs)

    def step(self, actions: torch.Tensor):
        r = self.sim.step(actions.detach().cpu().numpy().astype(np.float64))
        done = r.terminated | r.truncated
        obs = self.sim.reset(done)
        self._lin_vel_term += float(r.terms["lin_vel"].mean())
        self._steps += 1
        if self._steps % self.steps_per_env == 0:  # one rsl_rl iteration: the command curriculum's epoch
            self.sim.update_command_curriculum(self._lin_vel_term / self.steps_per_env)
            self._lin_vel_term = 0.0
        extras = {"time_outs": torch.from_numpy(r.truncated)}
        return (self._obs(obs), torch.from_numpy(r.reward).to(torch.float32), torch.from_numpy(done), extras)

    def close(self) -> None:
        self.sim.close()


class RslRlActor:
    """rsl_rl's deterministic policy as `act(tensor) -> tensor` (what the evaluations call)."""

    def __init__(self, policy):
        self.policy = policy

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        from tensordict import TensorDict

        return self.policy(TensorDict({"policy": obs.to(torch.float32)}, batch_size=[obs.shape[0]]))


def train_rsl_rl(cfg: TrainConfig, budget_s: float) -> tuple[RslRlActor, dict[str, Any]]:
    try:
        from rsl_rl.runners import OnPolicyRunner
    except ImportError:
        raise PeerMissing(f"the peer needs {PEER}: pip install 'agile-cli[peer]'") from None
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.torch_threads)
    env = RslRlEnv(cfg, cfg.seed)
    # rsl_rl prints its models to stdout: send that to stderr, so `--json` stays one object
    with contextlib.redirect_stdout(sys.stderr):
        runner = OnPolicyRunner(env, rsl_rl_config(cfg), log_dir=None, device="cpu")
        started = time.perf_counter()
        iterations = 0
        while time.perf_counter() - started < budget_s:
            runner.learn(1)
            iterations += 1
        wall = time.perf_counter() - started
    env.close()
    return RslRlActor(runner.get_inference_policy()), {"iterations": iterations, "wall_s": wall,
                                                     "command_scale": env.sim.command_scale}


def train_agile(cfg: TrainConfig, budget_s: float, run_dir: Path) -> tuple[Any, dict[str, Any]]:
    from agile_cli.pipeline import runs
    from agile_cli.run.run import load_policy

    if run_dir.exists():
        shutil.rmtree(run_dir)
    started = time.perf_counter()
    runs.start_training(cfg, run_dir, time_budget_s=budget_s)
    wall = time.perf_counter() - started
    actor, _, _ = load_policy(run_dir)
    from agile_cli.tracking.manifest import MetricsLog

    records = MetricsLog.read(run_dir / "metrics.jsonl")
    return actor, {"iterations": len(records), "wall_s": wall, "command_scale": records[-1].get("command_scale"),
                   "run_dir": str(run_dir)}


def evaluate_learner(actor, cfg: TrainConfig, seed: int = 0) -> dict[str, Any]:
    quick = quick_evaluate(PolicyController(actor), cfg.env)
    omni = omnidirectional_tracking(PolicyController(actor), cfg.env, seed)
    grid = command_grid(PolicyController(actor), cfg.env, seed, **PEER_GRID)
    return {"quick": quick, "omnidirectional": omni.summary, "command_grid": grid.summary}


LEARNERS = ("rsl_rl", "agile")


def bench_peer(budget_s: float, seed: int = 0, preset: str = "small", run_dir: Path | None = None, *,
               overrides: Sequence[str] = (), learners: Sequence[str] = LEARNERS) -> dict[str, Any]:
    """Train the `learners` for `budget_s` each on one seed (rsl_rl first), then evaluate them.
    `overrides` (`section.key=value`) apply to the config both share (env, batch, network) and
    to agile's PPO: `--set ppo.desired_kl=0.01 --learner agile` is one ablation."""
    cfg = resolve_config(preset, overrides=list(overrides), seed=seed)
    out: dict[str, Any] = {"budget_s": budget_s, "seed": seed, "preset": preset, "overrides": list(overrides)}
    if "rsl_rl" in learners:
        rsl_actor, rsl = train_rsl_rl(cfg, budget_s)
        out["rsl_rl"] = {**rsl, **evaluate_learner(rsl_actor, cfg, seed)}
    if "agile" in learners:
        agile_actor, agile = train_agile(cfg, budget_s, Path(run_dir or default_agile_run_dir(seed, overrides)))
        out["agile"] = {**agile, **evaluate_learner(agile_actor, cfg, seed)}
    out["machine"] = bench_machine()
    out["differences"] = learner_differences(cfg)
    out["omnidirectional_error_ratio_agile_over_rsl_rl"] = _ratio(_omni_error(out, "agile"), _omni_error(out, "rsl_rl"))
    return out


def default_agile_run_dir(seed: int, overrides: Sequence[str] = ()) -> Path:
    """runs/bench-peer-agile-s<seed>, with a short hash of the overrides when there are any,
    so that an ablation does not replace the default's run."""
    if not overrides:
        return Path("runs") / f"bench-peer-agile-s{seed}"
    digest = hashlib.sha256("\n".join(overrides).encode()).hexdigest()[:8]
    return Path("runs") / f"bench-peer-agile-s{seed}-{digest}"


def bench_peer_seeds(budget_s: float, seeds: Sequence[int], preset: str = "small", *, overrides: Sequence[str] = (),
                     learners: Sequence[str] = LEARNERS, run_root: Path | None = None, log=None) -> dict[str, Any]:
    """`bench_peer` on each seed in turn, and the comparison over seeds: seeds of one learner
    differ by up to ~2x in omnidirectional error, so one seed's ratio is weak evidence. The
    headline is the ratio of the seed means; the per-seed ratios come with it."""
    runs = []
    for seed in seeds:
        if log:
            log(f"seed {seed}: training {' then '.join(learners)}, {budget_s:g} s each")
        run_dir = None if run_root is None else Path(run_root) / f"agile-s{seed}"
        runs.append(bench_peer(budget_s, seed, preset, run_dir, overrides=overrides, learners=learners))
    means = {name: float(np.mean([_omni_error(r, name) for r in runs])) for name in learners}
    return {
        "budget_s": budget_s, "preset": preset, "seeds": list(seeds), "overrides": list(overrides),
        "learners": list(learners), "runs": runs,
        "omnidirectional_error_mean_mps": means,
        "omnidirectional_error_ratio_of_means": _ratio(means.get("agile"), means.get("rsl_rl")),
        "omnidirectional_error_ratio_per_seed": [r["omnidirectional_error_ratio_agile_over_rsl_rl"] for r in runs],
        "machine": runs[0]["machine"] if runs else None,
        "differences": runs[0]["differences"] if runs else [],
    }


def _omni_error(out: dict[str, Any], learner: str) -> float | None:
    return out[learner]["omnidirectional"]["xy_error_mps"] if learner in out else None


def _ratio(agile: float | None, rsl: float | None) -> float | None:
    return agile / rsl if agile is not None and rsl else None
