"""The agent protocol and registry, as ``agents.Agent`` / ``agents.make``: both live in :mod:`slam_gym.registry`,
the one registry that the env's harness (evaluation, leaderboard, CLI) uses too."""

from slam_gym.registry import Agent, make, names, register

__all__ = ["Agent", "register", "make", "names"]
