"""Recorded logs as environments: the generic replay, your own logs, UTIAS MRCLAM and Victoria Park.

- :mod:`slam_gym.recorded.source`: the generic recorded source (:class:`RecordedSource`), which replays a log's
  frames with the interface of :class:`~slam_gym.sources.SimulatedSource`, and its helpers (zero-order hold of the
  inputs, pose interpolation, frames from flat detection lists);
- :mod:`slam_gym.recorded.mrclam`: :class:`MrclamEnv` (``SlamGym/Mrclam-v0``);
- :mod:`slam_gym.recorded.victoria_park`: :class:`VictoriaParkEnv` (``SlamGym/VictoriaPark-v0``).

The data-set envs are thin subclasses of :class:`~slam_gym.env.SlamGymEnv` that build their source from the data
directory; without the data ``gym.make`` raises :class:`~slam_gym.datasets.DataNotFoundError` saying what to
download where. Every public name of the submodules is importable from here.
"""

from __future__ import annotations

from .mrclam import (MRCLAM_COMMAND_DELAY, MRCLAM_INPUT_PERIOD, MRCLAM_SCENARIO, VICON_MAX_GAP, MrclamEnv,
                     MrclamSource)
from .source import (RECORDED_FIELDS, RecordedSource, TruthCoverageWarning, episode_frames, frames_from_detections,
                     in_view, interpolate_poses, zero_order_hold)
from .victoria_park import (GPS_MATCH_WINDOW, VICTORIA_PARK_INITIAL_HEADING, VICTORIA_PARK_INPUT_PERIOD,
                            VICTORIA_PARK_SCENARIO, ReferenceAssociations, VictoriaParkEnv, VictoriaParkSource)

__all__ = [
    "zero_order_hold",
    "interpolate_poses",
    "in_view",
    "frames_from_detections",
    "episode_frames",
    "RECORDED_FIELDS",
    "RecordedSource",
    "TruthCoverageWarning",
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
