"""A run directory, read: its config, manifest, stage markers, policy and composite controller.

This is the floor the stages stand on: they get a run's config, policy and composite
through `Run` (and a run's controller through `run.controller`, built on it); they write
their own stage folders, and `pipeline/`, the roof, writes the training side. File names
are `run.layout`'s. Layout of `runs/<run>/`:

  manifest.json      how the run was produced (config, hash, seed, git, versions, host, threads)
  config.toml        the fully resolved configuration
  checkpoints/       train-stage checkpoints (atomic), `latest` pointer
  metrics.jsonl      one line per epoch
  rollouts*.mcap     episode and epoch messages (one segment per start/resume)
  train/             stage marker COMPLETE.json and the final `policy.pt`
  curriculum/        the curriculum stage: its own checkpoints, metrics, MCAP and policy.pt
                     (policy-incomplete.pt and INCOMPLETE.json if it never reached the last terrain)
  impact-test/, mirror/, evaluate/, export/   the later stages (see `run.stages`)
  .lock, .lock.json  the writer's lock and its holder (`run.lock`)
"""

from __future__ import annotations

import json
import logging
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agile_cli.rl.config import TrainConfig
from agile_cli.run.layout import (
    COMPOSITE_FILE, CONFIG_FILE, INCOMPLETE_FILE, MANIFEST_FILE, POLICY_FILE, RunError, require_run_dir,
)
from agile_cli.run.stages import marker_path, require_complete, stage_dir
from agile_cli.tracking.manifest import RunManifest

if TYPE_CHECKING:  # torch is imported by the methods that load weights: reading a config stays light
    from agile_cli.rl.actor_critic import ActorMean
log = logging.getLogger(__name__)  # unconfigured, warnings reach stderr as bare lines


def resolved_dict(cfg: TrainConfig) -> dict[str, Any]:
    return cfg.model_dump(mode="json")


@dataclass(frozen=True)
class Run:
    """One run directory. Cheap to make; every accessor reads the files when called."""

    path: Path

    @classmethod
    def open(cls, path: Path) -> "Run":
        """The run at `path`; RunError if it is not a run directory."""
        return cls(require_run_dir(path))

    @property
    def name(self) -> str:
        return self.path.name

    # ------------------------------------------------------------------ files
    def config(self) -> TrainConfig:
        file = self.path / CONFIG_FILE
        try:
            return TrainConfig.model_validate(tomllib.loads(file.read_text()))
        except FileNotFoundError:
            raise RunError(f"{file}: not a run directory (no {CONFIG_FILE})") from None
        except Exception as e:  # noqa: BLE001 - report any parse/validation problem with the file name
            raise RunError(f"{file}: unreadable run config: {e}") from None

    def manifest(self) -> RunManifest:
        return RunManifest.load(self.path / MANIFEST_FILE)

    def stage_dir(self, stage: str) -> Path:
        return stage_dir(self.path, stage)

    def is_complete(self, stage: str) -> bool:
        """The stage's marker exists (its inputs are not re-hashed here)."""
        return marker_path(self.path, stage).exists()

    def require(self, stage: str) -> dict[str, Any]:
        """The marker of a stage that must be complete (StageError naming what to run)."""
        return require_complete(self.path, stage)

    # ------------------------------------------------------------------ policies
    def curriculum_incomplete(self) -> dict | None:
        """What an incomplete curriculum stage reached (its INCOMPLETE.json), else None."""
        file = self.stage_dir("curriculum") / INCOMPLETE_FILE
        try:
            return json.loads(file.read_text())
        except FileNotFoundError:
            return None
        except ValueError:
            raise RunError(f"{file}: damaged (not JSON); rerun `agile curriculum --force`") from None

    def policy_path(self, stage: str | None = None) -> Path:
        """The file of the run's trained actor: the curriculum's if finished, else train's,
        else the latest training checkpoint (or exactly `stage`'s policy)."""
        from agile_cli.rl.checkpoint import latest_checkpoint

        for name in [stage] if stage else ["curriculum", "train"]:
            file = self.stage_dir(name) / POLICY_FILE
            if file.exists():
                return file
        if stage is None:
            latest = latest_checkpoint(self.path / "checkpoints")
            if latest is not None:
                return latest
        raise RunError(f"{self.path}: no trained policy (no train/policy.pt and no checkpoint)")

    def load_policy(self, stage: str | None = None) -> tuple[ActorMean, TrainConfig, str]:
        """The trained actor (see `policy_path`), the run's config and the file it came from.
        An incomplete curriculum is said so on stderr: its policy is not the one served."""
        from agile_cli.env.observation import ACTION_SIZE
        from agile_cli.rl.actor_critic import ActorMean
        from agile_cli.rl.checkpoint import load_checkpoint

        cfg = self.config()
        path = self.policy_path(stage)
        weights = load_checkpoint(path)
        actor = ActorMean(cfg.env.obs_layout.size, ACTION_SIZE, cfg.network.hidden, cfg.ppo.init_noise_std)
        actor.load_state_dict(weights["actor"])
        actor.eval()
        incomplete = self.curriculum_incomplete() if stage is None else None
        if incomplete is not None:
            log.warning(f"warning: {self.path}: the curriculum stage is incomplete (it reached "
                        f"{incomplete['terrain_reached']} of {', '.join(incomplete['terrains'])}); using {path}")
        return actor, cfg, str(path)

    def composite_payload(self, served: tuple[ActorMean, TrainConfig, str] | None = None) -> dict[str, Any]:
        """The mirror stage's composite controller payload, checked against the run's
        current policy (`served`: what `load_policy()` returned, if the caller has it): a
        composite built from another policy (a later curriculum or a retraining) is stale,
        and is refused rather than evaluated or exported."""
        import torch

        from agile_cli.rl.checkpoint import load_checkpoint

        self.require("mirror")
        payload = load_checkpoint(self.stage_dir("mirror") / COMPOSITE_FILE)
        actor, _, source = served or self.load_policy()
        current = actor.state_dict()
        stored = payload["actor"]
        if stored.keys() != current.keys() or not all(torch.equal(stored[k], current[k]) for k in current):
            raise RunError(
                f"run {self.name}: the mirror stage was built from {payload['policy_source']}, which is not the run's "
                f"current policy {source}; rerun `agile impact-test --force` and `agile mirror --force`")
        return payload


# Shortcuts for the common reads.
def read_run_config(run_dir: Path) -> TrainConfig:
    return Run(Path(run_dir)).config()


def load_policy(run_dir: Path, stage: str | None = None) -> tuple[ActorMean, TrainConfig, str]:
    return Run(Path(run_dir)).load_policy(stage)

