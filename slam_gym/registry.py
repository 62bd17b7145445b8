"""The agent protocol and the one agent registry: ``agents.make``, ``slam_gym.evaluate``, the CLI and the
leaderboard all look names up here.

A name resolves, in this order, to

1. a factory registered in this process with :func:`register` (a callable, or a lazy ``"module:attr"`` string);
2. an entry point of the ``slam_gym.agents`` group: the built-in agents are declared there (pyproject.toml), and
   another installed distribution joins by declaring its own;
3. only with ``allow_import=True``: a ``"module:attr"`` reference, which imports that module and so **runs its
   code**. Grid files and command lines are shared between people, so this is off unless the user opts in
   (``--allow-import`` on the command line).

Whatever the factory returns is checked against :class:`Agent` before it is handed out.
"""

from __future__ import annotations

import importlib
import pickle
from importlib import metadata
from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np

from .problem import AssociationProblem

__all__ = ["Agent", "ENTRY_POINT_GROUP", "register", "names", "make", "factory", "is_registered",
           "runtime_entries", "install_runtime_entries"]

ENTRY_POINT_GROUP = "slam_gym.agents"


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


_RUNTIME: dict[str, str | Callable[..., Any]] = {}


def _entry_points() -> dict[str, metadata.EntryPoint]:
    return {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}


def _check_name(name) -> None:
    if not isinstance(name, str) or not name or ":" in name:
        raise ValueError(f"an agent name must be a non-empty string without ':', got {name!r}")


def register(name: str, factory: str | Callable[..., Any], *, overwrite: bool = False) -> None:
    """Register an agent under ``name`` for this process: a callable returning the agent, or a lazy
    ``"module:attr"`` string (imported on first use: registering it is the opt-in).

    The name then works everywhere a built-in name does (``agents.make``, ``slam_gym.evaluate``, ``slam-gym run``
    called in this process, the leaderboard; its worker processes get the factory by reference, so it must be a
    module-level function or class, or a string).
    """
    _check_name(name)
    if not (callable(factory) or (isinstance(factory, str) and ":" in factory)):
        raise ValueError(f"agent {name!r}: the factory must be a callable or a 'module:attr' string, got {factory!r}")
    if is_registered(name) and not overwrite:
        raise ValueError(f"agent {name!r} is already registered (pass overwrite=True to replace it)")
    _RUNTIME[name] = factory


def is_registered(name: str) -> bool:
    """Whether ``name`` is a registered name (run time or entry point); ``module:attr`` references are not."""
    return name in _RUNTIME or name in _entry_points()


def names() -> list[str]:
    """Every registered agent name: the ``slam_gym.agents`` entry points and those registered in this process."""
    return sorted(set(_RUNTIME) | set(_entry_points()))


def _import(ref: str, what: str):
    module, _, attr = ref.partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"cannot import agent {what}: {exc}") from exc


def factory(name: str, *, allow_import: bool = False) -> Callable[..., Any]:
    """The factory behind a name (see the module docstring for the order of the look-up).

    Raises ValueError for an unknown name, for a ``module:attr`` reference without ``allow_import`` and for one
    that does not import; an ImportError of an entry point's own dependencies (e.g. torch) passes through.
    """
    if not isinstance(name, str):
        raise ValueError(f"an agent name must be a string, got {name!r}")
    if name in _RUNTIME:
        found = _RUNTIME[name]
        return _import(found, f"{name!r} ({found})") if isinstance(found, str) else found
    eps = _entry_points()
    if name in eps:
        return eps[name].load()
    if ":" in name:
        if not allow_import:
            raise ValueError(f"agent {name!r} is not a registered name; as 'module:attr' it would import that module "
                             "and run its code, which needs an explicit opt-in: --allow-import on the command line, "
                             "allow_import=True in Python")
        return _import(name, repr(name))
    raise ValueError(f"unknown agent {name!r}; registered: {names()}")


def make(name: str, /, *, allow_import: bool = False, **settings) -> Agent:
    """A new agent by registered name (or, with ``allow_import``, by ``module:attr``) with keyword settings.

    The factory's result is checked against :class:`Agent`: something without ``name``, ``reset`` and ``act`` is
    refused with a TypeError that names the factory and what is missing.
    """
    f = factory(name, allow_import=allow_import)
    agent = f(**settings)
    if not isinstance(agent, Agent):
        missing = [m for m in ("name", "reset", "act") if not hasattr(agent, m)]
        raise TypeError(f"agent {name!r}: its factory returned {type(agent).__name__} {_short(agent)}, which is not "
                        f"an Agent (missing {', '.join(missing)}; an agent has a name, reset(seed) and act(problem))")
    return agent


def _short(obj) -> str:
    text = repr(obj)
    return text if len(text) <= 60 else text[:57] + "..."


def runtime_entries(wanted) -> dict[str, str | Callable[..., Any]]:
    """The run-time registrations among ``wanted`` names, checked to pickle by reference (so that worker
    processes can install them with :func:`install_runtime_entries`); a ValueError names one that does not."""
    out = {n: _RUNTIME[n] for n in wanted if n in _RUNTIME}
    for n, f in out.items():
        try:
            pickle.dumps(f)
        except (pickle.PicklingError, AttributeError, TypeError) as exc:
            raise ValueError(f"agent {n!r} was registered with a factory that cannot reach worker processes ({exc}): "
                             "register a module-level function or class, or a 'module:attr' string") from None
    return out


def install_runtime_entries(entries: dict) -> None:
    """Install run-time registrations in this process (a leaderboard worker), replacing same-named ones."""
    _RUNTIME.update(entries)
