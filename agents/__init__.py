"""Reference agents behind one small protocol: ``agents.make(name, **settings)``.

The built-in agents are declared once, as ``slam_gym.agents`` entry points in pyproject.toml; ``register`` adds
agents for this process only.
"""

from .base import Agent, make, names, register

__all__ = ["Agent", "make", "names", "register"]
