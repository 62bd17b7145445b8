"""Recorded logs as environments: the generic replay, your own logs, UTIAS MRCLAM and Victoria Park.

- :mod:`slam_gym.recorded.source`: the generic recorded source (:class:`RecordedSource`), which replays a log's
  frames with the interface of :class:`~slam_gym.sources.SimulatedSource`, and its helpers (zero-order hold of the
  inputs, pose interpolation, frames from flat detection lists);
- :mod:`slam_gym.recorded.env`: :class:`RecordedEnv`, the base of the envs below;
- :mod:`slam_gym.recorded.log`: your own log, :class:`RecordedLog` (built from flat lists by
  :meth:`RecordedLog.from_detections`, saved and read as a plain ``.npz`` file);
- :mod:`slam_gym.recorded.log_env`: :class:`RecordedLogEnv` (``SlamGym/RecordedLog-v0``), a log with your models;
- :mod:`slam_gym.recorded.manifest`: logs registered in the data directory (``datasets.toml``,
  :func:`register_log`), which every process sees by name;
- :mod:`slam_gym.recorded.reference`: :class:`ReferenceAssociations`, identities for a log without origin truth;
- :mod:`slam_gym.recorded.mrclam`: :class:`MrclamEnv` (``SlamGym/Mrclam-v0``);
- :mod:`slam_gym.recorded.victoria_park`: :class:`VictoriaParkEnv` (``SlamGym/VictoriaPark-v0``).

The data-set envs are thin subclasses of :class:`~slam_gym.env.SlamGymEnv` that build their source from the data
directory; without the data ``gym.make`` raises :class:`~slam_gym.datasets.DataNotFoundError` saying what to
download where. Every public name of the submodules is importable from here.
"""

from __future__ import annotations

from .env import RecordedEnv
from .log import LOG_FORMAT, LOG_FORMAT_VERSION, RecordedLog, load_log, log_scenario
from .log_env import RecordedLogEnv
from .manifest import (LOG_FOLDER, MANIFEST, MOTION_MODELS, SENSOR_MODELS, RegisteredLog, load_registered,
                       model_from_spec, model_spec, register_log, registered_logs)
from .mrclam import (MRCLAM_COMMAND_DELAY, MRCLAM_INPUT_PERIOD, MRCLAM_SCENARIO, VICON_MAX_GAP, MrclamEnv,
                     MrclamSource)
from .source import (RECORDED_FIELDS, RecordedSource, TruthCoverageWarning, episode_frames, frames_from_detections,
                     in_view, interpolate_poses, zero_order_hold)
from .reference import ReferenceAssociations
from .victoria_park import (GPS_MATCH_WINDOW, VICTORIA_PARK_INITIAL_HEADING, VICTORIA_PARK_INPUT_PERIOD,
                            VICTORIA_PARK_SCENARIO, VictoriaParkEnv, VictoriaParkSource)

__all__ = [
    "zero_order_hold",
    "interpolate_poses",
    "in_view",
    "frames_from_detections",
    "episode_frames",
    "RECORDED_FIELDS",
    "RecordedSource",
    "TruthCoverageWarning",
    "RecordedEnv",
    "RecordedLog",
    "RecordedLogEnv",
    "load_log",
    "log_scenario",
    "LOG_FORMAT",
    "LOG_FORMAT_VERSION",
    "register_log",
    "registered_logs",
    "load_registered",
    "RegisteredLog",
    "model_spec",
    "model_from_spec",
    "MANIFEST",
    "LOG_FOLDER",
    "MOTION_MODELS",
    "SENSOR_MODELS",
    "MrclamSource",
    "MrclamEnv",
    "MRCLAM_SCENARIO",
    "MRCLAM_INPUT_PERIOD",
    "MRCLAM_COMMAND_DELAY",
    "VICON_MAX_GAP",
    "VictoriaParkSource",
    "VictoriaParkEnv",
    "ReferenceAssociations",
    "VICTORIA_PARK_SCENARIO",
    "VICTORIA_PARK_INITIAL_HEADING",
    "VICTORIA_PARK_INPUT_PERIOD",
    "GPS_MATCH_WINDOW",
]
