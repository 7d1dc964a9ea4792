"""Scripted controllers the evaluation tests share (the negative controls): importable from
any test module of this folder (pytest puts a test's folder on sys.path)."""

import numpy as np

from agile_cli.env.observation import ACTION_SIZE


class StandStill:
    """Zero actions: the drive holds the standing pose, whatever the command. Records the size
    of every reset mask it is given."""

    def __init__(self):
        self.resets: list[int] = []

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros((obs.shape[0], ACTION_SIZE))

    def reset(self, mask: np.ndarray) -> None:
        self.resets.append(len(mask))
