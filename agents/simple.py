"""The oracle (ground-truth associations, for back-end tests) and a seeded random agent."""

from __future__ import annotations

import numpy as np

from slam_gym.oracle import oracle_decisions
from slam_gym.problem import CLUTTER, DEFER, NEW, AssociationProblem


class OracleAgent:
    """Associates by ground truth; the one agent the harness hands truth to (``uses_truth``).

    See :func:`slam_gym.oracle.oracle_decisions` for the rule. It never defers.
    """

    name = "oracle"
    uses_truth = True

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, problem: AssociationProblem, truth=None) -> np.ndarray:
        if truth is None:
            raise ValueError("the oracle needs truth=(origin, landmark_truth), e.g. env.unwrapped.oracle_view()")
        origin, landmark_truth = truth
        return oracle_decisions(problem, np.asarray(origin), np.asarray(landmark_truth))


class RandomAgent:
    """Uniform over each measurement's allowed choices (gated landmarks not yet taken in its frame, NEW, CLUTTER,
    DEFER where allowed), from its own seeded generator."""

    name = "random"

    def __init__(self, seed: int | None = None):
        self._seed = seed
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(self._seed if seed is None else seed)

    def act(self, problem: AssociationProblem) -> np.ndarray:
        out = np.empty(problem.n_measurements, dtype=np.int64)
        taken: set[tuple[int, int]] = set()
        for i in range(problem.n_measurements):
            f = int(problem.z_frame[i])
            options = [int(problem.landmark_ids[c]) for c in problem.candidates(i)
                       if (f, int(problem.landmark_ids[c])) not in taken]
            options += [NEW, CLUTTER] + ([DEFER] if problem.can_defer[i] else [])
            out[i] = options[self.rng.integers(len(options))]
            if out[i] >= 0:
                taken.add((f, int(out[i])))
        return out
