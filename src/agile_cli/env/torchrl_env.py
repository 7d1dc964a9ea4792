"""The batched A1 as a TorchRL `EnvBase` (batch_size [N]).

A thin adapter: numpy arrays from `A1Batch` become tensors of a TensorDict. Partial
resets come in through the standard `"_reset"` mask, so TorchRL collectors read the true
terminal observation in `("next", "observation")` before the environment restarts, and
`terminated` (a fall: no bootstrap) is kept apart from `truncated` (time limit).
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded, Categorical
from torchrl.envs import EnvBase

from agile_cli.env.batched import A1Batch
from agile_cli.env.config import EnvConfig
from agile_cli.env.observation import ACTION_SIZE, OBS_SIZE


class AgileEnv(EnvBase):
    """TorchRL view of `A1Batch`. `self.sim` gives the numpy engine (logs, evaluation)."""

    batch_locked = True

    def __init__(self, cfg: EnvConfig, seed: int = 0, device: str = "cpu"):
        super().__init__(device=device, batch_size=torch.Size([cfg.num_envs]))
        self.cfg = cfg
        self.sim = A1Batch(cfg, seed)
        self._restored = False
        n = cfg.num_envs
        self.observation_spec = Composite(
            observation=Unbounded(shape=(n, OBS_SIZE), dtype=torch.float32),
            side=Categorical(3, shape=(n, 1), dtype=torch.int64),  # command side + 1: 0 right, 1 none, 2 left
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
        self.last_terms: dict[str, np.ndarray] = {}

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
            {**self._obs_td(obs), "done": false, "terminated": false.clone(), "truncated": false.clone()},
            batch_size=self.batch_size,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").detach().cpu().numpy().astype(np.float64)
        # the network's mean, when a policy wrote it and the config asks for it (ControlConfig.last_action)
        loc = tensordict.get("loc", None) if self.cfg.control.last_action == "mean" else None
        policy_output = None if loc is None else loc.detach().cpu().numpy().astype(np.float64)
        r = self.sim.step(action, policy_output)
        self.last_terms = r.terms
        term = torch.from_numpy(r.terminated).unsqueeze(-1)
        trunc = torch.from_numpy(r.truncated).unsqueeze(-1)
        return TensorDict(
            {
                **self._obs_td(r.obs),
                "reward": torch.from_numpy(r.reward).to(torch.float32).unsqueeze(-1),
                "done": term | trunc,
                "terminated": term,
                "truncated": trunc,
            },
            batch_size=self.batch_size,
        )

    def restore(self, sim_state: dict) -> None:
        """Continue from a saved simulation state: the next full `reset()` (the one a new
        collector makes) returns the saved observations instead of starting new episodes."""
        self.sim.load_state_dict(sim_state)
        self._restored = True

    def _set_seed(self, seed: int | None) -> None:
        # The simulation is seeded at construction; re-seeding restarts its RNG stream.
        if seed is not None:
            self.sim.rng = np.random.default_rng(seed)

    def close(self, **kwargs) -> None:
        self.sim.close()
        super().close(**kwargs)
