"""Agents for the leaderboard tests, importable as ``leaderboard_agents:...`` by worker processes."""

import numpy as np

from slam_gym import CLUTTER


class Boom:
    """Raises on its third decision: the grid must record the error and go on."""

    name = "boom"

    def reset(self, seed=None):
        self.calls = 0

    def act(self, problem):
        self.calls += 1
        if self.calls == 3:
            raise RuntimeError("boom on purpose")
        return np.full(problem.n_measurements, CLUTTER)


class AllClutter:
    """A user's agent from outside the project (given as module:Class)."""

    name = "all-clutter"

    def reset(self, seed=None):
        pass

    def act(self, problem):
        return np.full(problem.n_measurements, CLUTTER)
