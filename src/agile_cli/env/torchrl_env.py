"""The batched A1 as a TorchRL `EnvBase` (batch_size [N]).

A thin adapter: numpy arrays from `A1Batch` become tensors of a TensorDict. Partial
resets come in through the standard `"_reset"` mask, so TorchRL collectors read the true
terminal observation in `("next", "observation")` before the environment restarts, and
`terminated` (a fall: no bootstrap) is kept apart from `truncated` (time limit).

Every step also returns its statistics under `"stats"` (as rsl_rl's env returns
`extras`): the reward terms, the true tracking errors, whether a push or a divergence
happened, the command's side, and how each episode stands (`"episode"`: command, side,
length, return, reward-term sums, fell), to be read where the step is `done`. The
trainer computes an epoch's record from the collected batch alone; it never reaches
into the simulator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded, Categorical
from torchrl.envs import EnvBase

from agile_cli.env.batched import A1Batch
from agile_cli.env.config import EnvConfig
from agile_cli.env.core import REWARD_TERMS
from agile_cli.env.seeding import rng as seeded_rng
from agile_cli.env.observation import ACTION_SIZE


class AgileEnv(EnvBase):
    """TorchRL view of `A1Batch`. `self.sim` gives the numpy engine (logs, evaluation)."""

    batch_locked = True

    def __init__(self, cfg: EnvConfig, seed: int = 0, device: str = "cpu"):
        super().__init__(device=device, batch_size=torch.Size([cfg.num_envs]))
        self.cfg = cfg
        self.sim = A1Batch(cfg, seed)
        self._restored = False
        n = cfg.num_envs
        terms = len(REWARD_TERMS)
        self.observation_spec = Composite(
            observation=Unbounded(shape=(n, cfg.obs_layout.size), dtype=torch.float32),
            side=Categorical(3, shape=(n, 1), dtype=torch.int64),  # command side + 1: 0 right, 1 none, 2 left
            stats=Composite(
                terms=Unbounded(shape=(n, terms), dtype=torch.float64),  # REWARD_TERMS order, unweighted
                tracking_error=Unbounded(shape=(n, 3), dtype=torch.float64),
                side=Categorical(3, shape=(n,), dtype=torch.int64),  # of the command in force, + 1
                pushed=Categorical(2, shape=(n,), dtype=torch.bool),
                diverged=Categorical(2, shape=(n,), dtype=torch.bool),
                episode=Composite(
                    command=Unbounded(shape=(n, 3), dtype=torch.float64),
                    side=Categorical(3, shape=(n,), dtype=torch.int64),  # the episode's side + 1
                    length=Unbounded(shape=(n,), dtype=torch.int64),
                    ret=Unbounded(shape=(n,), dtype=torch.float64),
                    terms=Unbounded(shape=(n, terms), dtype=torch.float64),
                    fell=Categorical(2, shape=(n,), dtype=torch.bool),
                    shape=(n,),
                ),
                shape=(n,),
            ),
            shape=(n,),
        )
        clip = cfg.control.action_clip
        self.action_spec = Bounded(low=-clip, high=clip, shape=(n, ACTION_SIZE), dtype=torch.float32)
        self.reward_spec = Unbounded(shape=(n, 1), dtype=torch.float32)
        self.done_spec = Composite(
            done=Categorical(2, shape=(n, 1), dtype=torch.bool),
            terminated=Categorical(2, shape=(n, 1), dtype=torch.bool),
            truncated=Categorical(2, shape=(n, 1), dtype=torch.bool),
            shape=(n,),
        )

    def _obs_td(self, obs: np.ndarray) -> dict[str, torch.Tensor]:
        side = torch.from_numpy(self.sim.episode_side.astype(np.int64) + 1).unsqueeze(-1)
        return {"observation": torch.from_numpy(obs).to(torch.float32), "side": side}

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        n = self.cfg.num_envs
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(n).cpu().numpy()
        elif self._restored:
            mask = np.zeros(n, dtype=bool)  # first full reset after `restore`: continue where we were
        else:
            mask = np.ones(n, dtype=bool)
        self._restored = False
        obs = self.sim.reset(mask)
        false = torch.zeros((n, 1), dtype=torch.bool)
        return TensorDict(
            {**self._obs_td(obs), "stats": self.observation_spec["stats"].zero(),
             "done": false, "terminated": false.clone(), "truncated": false.clone()},
            batch_size=self.batch_size,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").detach().cpu().numpy().astype(np.float64)
        # the network's mean, when a policy wrote it and the config asks for it (ControlConfig.last_action)
        loc = tensordict.get("loc", None) if self.cfg.control.last_action == "mean" else None
        policy_output = None if loc is None else loc.detach().cpu().numpy().astype(np.float64)
        r = self.sim.step(action, policy_output)
        term = torch.from_numpy(r.terminated).unsqueeze(-1)
        trunc = torch.from_numpy(r.truncated).unsqueeze(-1)
        return TensorDict(
            {
                **self._obs_td(r.obs),
                "stats": self._stats(r),
                "reward": torch.from_numpy(r.reward).to(torch.float32).unsqueeze(-1),
                "done": term | trunc,
                "terminated": term,
                "truncated": trunc,
            },
            batch_size=self.batch_size,
        )

    def _stats(self, r) -> TensorDict:
        info, episode = r.info, r.info["episode"]
        f64 = lambda a: torch.as_tensor(a, dtype=torch.float64)  # noqa: E731  (logged values keep numpy's precision)
        n = self.cfg.num_envs
        return TensorDict({
            "terms": f64(np.stack([r.terms[k] for k in REWARD_TERMS], axis=1)),
            "tracking_error": f64(info["tracking_error"]),
            "side": torch.from_numpy(info["side"].astype(np.int64) + 1),
            "pushed": torch.from_numpy(info["pushed"]), "diverged": torch.from_numpy(info["diverged"]),
            "episode": TensorDict({
                "command": f64(episode["command"]), "side": torch.from_numpy(episode["side"].astype(np.int64) + 1),
                "length": torch.from_numpy(episode["length"]), "ret": f64(episode["return"]),
                "terms": f64(episode["terms"]), "fell": torch.from_numpy(info["fell"]),
            }, batch_size=[n]),
        }, batch_size=[n])

    # The command curriculum: the trainer steers it through the env, not the simulator.
    @property
    def command_scale(self) -> float:
        return self.sim.command_scale

    @command_scale.setter
    def command_scale(self, value: float) -> None:
        self.sim.command_scale = value

    def terrain_levels(self) -> dict[str, float]:
        return self.sim.terrain_levels()

    def update_command_curriculum(self, lin_vel_tracking: float) -> float:
        return self.sim.update_command_curriculum(lin_vel_tracking)

    def state_dict(self) -> dict:
        """The simulation's full state (for checkpoints)."""
        return self.sim.state_dict()

    def restore(self, sim_state: dict) -> None:
        """Continue from a saved simulation state: the next full `reset()` (the one a new
        collector makes) returns the saved observations instead of starting new episodes."""
        self.sim.load_state_dict(sim_state)
        self._restored = True

    def _set_seed(self, seed: int | None) -> None:
        # The simulation is seeded at construction; re-seeding restarts its RNG stream.
        if seed is not None:
            self.sim.rng = seeded_rng(seed, "sim")

    def close(self, **kwargs) -> None:
        self.sim.close()
        super().close(**kwargs)


@dataclass
class FinishedEpisodes:
    """Episodes that ended during the last steps, as parallel arrays (for the logs)."""

    env: np.ndarray
    command: np.ndarray  # (k, 3)
    side: np.ndarray  # +1 left, -1 right, 0 none
    length: np.ndarray
    fell: np.ndarray
    timed_out: np.ndarray
    ret: np.ndarray
    terms: dict[str, np.ndarray]


def finished_episodes(batch: TensorDictBase) -> FinishedEpisodes:
    """The episodes that ended in a collected batch ([N, T]: envs, then time), in the order
    they ended (time, then env), from the steps' `("next", "stats", "episode")`."""
    done = batch.get(("next", "done")).squeeze(-1)  # (N, T)
    env, t = torch.nonzero(done, as_tuple=True)
    order = np.lexsort((env.numpy(), t.numpy()))
    env, t = env[order], t[order]
    ep = batch.get(("next", "stats", "episode"))[env, t]
    truncated = batch.get(("next", "truncated")).squeeze(-1)[env, t]
    terms = ep.get("terms").numpy()
    return FinishedEpisodes(
        env=env.numpy(), command=ep.get("command").numpy(), side=(ep.get("side").numpy() - 1).astype(np.int8),
        length=ep.get("length").numpy(), fell=ep.get("fell").numpy(), timed_out=truncated.numpy(),
        ret=ep.get("ret").numpy(), terms={k: terms[:, j] for j, k in enumerate(REWARD_TERMS)},
    )


def step_statistics(batch: TensorDictBase) -> dict[str, float | int]:
    """Per-sample means of the reward terms and true tracking errors, counts of samples by
    command side, pushes and divergences, over a collected batch."""
    stats = batch.get(("next", "stats"))
    terms = stats.get("terms").reshape(-1, len(REWARD_TERMS)).mean(0)
    errors = stats.get("tracking_error").reshape(-1, 3).mean(0)
    sides = torch.bincount(stats.get("side").reshape(-1), minlength=3)  # right, none, left
    return {
        **{f"term_{k}": float(v) for k, v in zip(REWARD_TERMS, terms)},
        **dict(zip(("err_vx", "err_vy", "err_wz"), (float(v) for v in errors))),
        "samples_right": int(sides[0]), "samples_none": int(sides[1]), "samples_left": int(sides[2]),
        "pushes": int(stats.get("pushed").sum()), "diverged": int(stats.get("diverged").sum()),
    }
