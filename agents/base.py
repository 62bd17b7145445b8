"""The agent protocol and the registry behind ``agents.make``."""

from __future__ import annotations

import importlib
from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np

from slam_gym.problem import AssociationProblem

__all__ = ["Agent", "register", "make", "names"]


@runtime_checkable
class Agent(Protocol):
    """Anything that decides data association.

    ``act`` returns one decision per pending measurement of the problem: a landmark id from
    ``problem.landmark_ids``, or ``slam_gym.NEW`` / ``CLUTTER`` / ``DEFER``. Optional members, used by the harness
    when present: ``uses_truth`` (True only for the oracle, which is then called as ``act(problem, truth=...)``),
    ``stats() -> dict`` (per-episode statistics), ``estimate() -> (pose (3,), landmarks (k, 2))`` for agents that keep
    their own estimate (PHD-SLAM), ``requires`` (a dict: importable module -> the extra that installs it, e.g.
    ``{"torch": "learn"}``; the leaderboard's ``"*"`` leaves an agent out when one is missing, and says so).
    """

    name: str

    def reset(self, seed: int | None = None) -> None: ...

    def act(self, problem: AssociationProblem) -> np.ndarray: ...


_REGISTRY: dict[str, str | Callable[..., Any]] = {}


def register(name: str, factory: str | Callable[..., Any], *, overwrite: bool = False) -> None:
    """Register an agent under ``name``: a callable returning the agent, or a lazy ``"module:Class"`` string."""
    if (name in _REGISTRY or name in _entry_points()) and not overwrite:
        raise ValueError(f"agent {name!r} is already registered")
    _REGISTRY[name] = factory


ENTRY_POINT_GROUP = "slam_gym.agents"


def _entry_points() -> dict[str, str]:
    from importlib import metadata

    return {ep.name: ep.value for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}


def names() -> list[str]:
    """Agent names: the ``slam_gym.agents`` entry points (the built-in agents are declared there, in
    pyproject.toml, and other distributions may add theirs) and those registered in this process."""
    return sorted(set(_REGISTRY) | set(_entry_points()))


def _load(ref: str):
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


def make(name: str, **kwargs) -> Agent:
    """A new agent by registered name (or ``"module:Class"``) with keyword settings."""
    eps = _entry_points()
    if name in _REGISTRY:
        factory = _REGISTRY[name]
    elif name in eps:
        factory = eps[name]
    elif ":" in name:
        try:
            factory = _load(name)
        except (ImportError, AttributeError) as exc:
            raise ValueError(f"cannot import agent {name!r}: {exc}") from exc
    else:
        raise ValueError(f"unknown agent {name!r}; registered: {names()} (or give 'module:Class')")
    if isinstance(factory, str):
        factory = _load(factory)
    return factory(**kwargs)
