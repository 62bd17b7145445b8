"""slam-gym: SLAM data association as a Gymnasium environment.

Importing the package registers the env ids (``SlamGym/...-v0``, :mod:`slam_gym.registration`). ``import slam_gym``
imports the env package's problem types and the registrations only: neither ``agents``, nor ``baselines``, nor the
harness. ``slam_gym.evaluate`` is :func:`slam_gym.evaluation.evaluate`, imported when it is first used.
"""

from __future__ import annotations

from .problem import CLUTTER, DEFER, NEW, AssociationProblem, Decisions
from .registration import RECORDED_ENVS, SIMULATED_ENVS, env_ids

__version__ = "0.1.0"

__all__ = ["NEW", "CLUTTER", "DEFER", "AssociationProblem", "Decisions", "SIMULATED_ENVS", "RECORDED_ENVS",
           "env_ids", "evaluate"]

_LAZY = ("evaluate",)  # names of the harness, imported on first use (PEP 562)


def __getattr__(name: str):
    if name == "evaluate":
        from .evaluation import evaluate

        globals()["evaluate"] = evaluate  # later look-ups find it without this hook
        return evaluate
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
