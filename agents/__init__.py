"""Reference agents behind one small protocol: ``agents.make(name, **settings)``."""

from .base import Agent, make, names, register

register("oracle", "agents.simple:OracleAgent")
register("random", "agents.simple:RandomAgent")

__all__ = ["Agent", "make", "names", "register"]
