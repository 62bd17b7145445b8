"""The slam-gym env ids, registered with gymnasium when this module is imported (``import slam_gym`` imports it).

The ids name their entry points as strings, so registering imports no env: ``gym.make`` imports
:mod:`slam_gym.env` or a module of :mod:`slam_gym.recorded` when an env is made. This module belongs to the env
package and imports nothing of the harness, ``agents`` or ``baselines``; the harness (the CLI, the leaderboard) reads the ids
from here.
"""

from __future__ import annotations

import gymnasium.envs.registration as gym_registration

__all__ = ["SIMULATED_ENVS", "RECORDED_ENVS", "LOG_ENVS", "env_ids"]

#: env id -> scenario preset of the simulated worlds
SIMULATED_ENVS = {
    "SlamGym/MdaCircle-v0": "MdaCircle",
    "SlamGym/MdaDense-v0": "MdaDense",
    "SlamGym/MdaDynamic-v0": "MdaDynamic",
    "SlamGym/PhdSynthetic-v0": "PhdSynthetic",
}

#: env id -> entry point of the recorded data sets; they register without the data, and ``gym.make`` then raises
#: :class:`~slam_gym.datasets.DataNotFoundError` saying what to download where
RECORDED_ENVS = {
    "SlamGym/VictoriaPark-v0": "slam_gym.recorded.victoria_park:VictoriaParkEnv",
    "SlamGym/Mrclam-v0": "slam_gym.recorded.mrclam:MrclamEnv",
}

#: env id -> entry point of a log of your own: ``gym.make(id, log=name)`` with a name registered in the data
#: directory (:func:`slam_gym.recorded.register_log`), or ``log=RecordedLog(...)`` in Python
LOG_ENVS = {"SlamGym/RecordedLog-v0": "slam_gym.recorded.log_env:RecordedLogEnv"}

for _env_id, _preset in SIMULATED_ENVS.items():
    if _env_id not in gym_registration.registry:
        gym_registration.register(id=_env_id, entry_point="slam_gym.env:SlamGymEnv", kwargs={"scenario": _preset})

for _env_id, _entry in {**RECORDED_ENVS, **LOG_ENVS}.items():
    if _env_id not in gym_registration.registry:
        gym_registration.register(id=_env_id, entry_point=_entry)


def env_ids() -> list[str]:
    """Every registered slam-gym env id (``SlamGym/...``), sorted.

    Returns
    -------
    ids : list of str
        the ids above and any other ``SlamGym/`` id registered in this process
    """
    return sorted(k for k in gym_registration.registry if k.startswith("SlamGym/"))
