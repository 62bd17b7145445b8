"""slam-gym: SLAM data association as a Gymnasium environment.

Importing the package registers the env ids (``SlamGym/...-v0``). ``slam_gym`` imports neither ``agents`` nor
``baselines``.
"""

from __future__ import annotations

import gymnasium.envs.registration as _gym_registration

from .problem import CLUTTER, DEFER, NEW, AssociationProblem, Decisions

__version__ = "0.1.0"

#: env id -> scenario preset of the simulated worlds
SIMULATED_ENVS = {
    "SlamGym/MdaCircle-v0": "MdaCircle",
    "SlamGym/MdaDense-v0": "MdaDense",
    "SlamGym/MdaDynamic-v0": "MdaDynamic",
    "SlamGym/PhdSynthetic-v0": "PhdSynthetic",
}

for _env_id, _preset in SIMULATED_ENVS.items():
    if _env_id not in _gym_registration.registry:
        _gym_registration.register(id=_env_id, entry_point="slam_gym.env:SlamGymEnv", kwargs={"scenario": _preset})


from .leaderboard import evaluate  # noqa: E402  (after the registrations it needs)


def env_ids() -> list[str]:
    """Every registered slam-gym env id."""
    return sorted(k for k in _gym_registration.registry if k.startswith("SlamGym/"))


__all__ = ["NEW", "CLUTTER", "DEFER", "AssociationProblem", "Decisions", "SIMULATED_ENVS", "env_ids", "evaluate"]

#: env id -> entry point of the recorded data sets; they register without the data, and ``gym.make`` then raises
#: :class:`~slam_gym.datasets.DataNotFoundError` saying what to download where
RECORDED_ENVS = {
    "SlamGym/VictoriaPark-v0": "slam_gym.recorded:VictoriaParkEnv",
    "SlamGym/Mrclam-v0": "slam_gym.recorded:MrclamEnv",
}

for _env_id, _entry in RECORDED_ENVS.items():
    if _env_id not in _gym_registration.registry:
        _gym_registration.register(id=_env_id, entry_point=_entry)

__all__ += ["RECORDED_ENVS"]
