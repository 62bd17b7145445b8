"""Named settings of the PHD-SLAM agents for the worlds they run on: ``agents.make("phd3", settings=NAME)``.

A preset is a set of :class:`~agents.phd.filter.PhdSettings` values; the agent's keyword arguments override it
(``agents.make("phd3", settings="victoria-park", n_particles=10)``). Without ``settings`` the agents keep the
synthetic-world values (the preset ``"synthetic"``, which changes nothing).

With ``env_models`` (the agents' default) the filter still takes R, Q_u, lambda_c and the field of view from the env's
problem; the presets give the same values for the envs they are written for (so they also hold with
``env_models=False``), and what the problem does not declare (the p_D model, the map-management thresholds and the
resampling rule) comes from the preset alone.

``"synthetic"``
    The paper's synthetic world (``SlamGym/PhdSynthetic-v0``, Table II): the :class:`PhdSettings` defaults.

``"victoria-park"``
    PHD-SLAM 3.0's Victoria Park settings (Kaltiokallio et al. 2024, Sec. VI-B, Table III; ``specs/phd-slam-3.md``,
    "Victoria Park in the same code"), for ``SlamGym/VictoriaPark-v0``:

    - field of view r <= 50 m, |bearing| <= 85 deg; p_D = 0.7 (1 - r / 50) inside it (``p_detect_model="linear"``);
    - R = diag(1 m, 1 deg)^2; Q_u = diag(1 m/s, 4 deg/s)^2 per input sample;
    - lambda_c = 5 / ((170 / 360) pi 50^2) = 1.348e-3 m^-2 (Poisson(5) clutter per scan spread over the field of view);
    - map estimate threshold eta_T = log 0.09 (``map_weight=0.09``); merge threshold 10 (squared Mahalanobis);
    - active-component buffer beyond the field of view +5 m and +5 deg;
    - resampling only when ESS <= 1 (``resample_ess_threshold=1``, the paper's T_ESS = 1, "to close large loops"):
      the particles resample only once all the weight sits on one of them.

    What the env already does and the agent does not: the env keeps the detections within r <= 50 m and
    |bearing| <= 85 deg, skips scans with no tree left, and adds the Poisson(5) clutter, uniform in r in [0, 50] m and
    bearing in [-85, 85] deg, to each kept scan (``VictoriaParkEnv``); its declared R, Q, clutter density and field of
    view are the values above. The p_D model and the thresholds belong to the filter.

``"mrclam"``
    The UTIAS MRCLAM camera (``SlamGym/Mrclam-v0``), from the data set's own figures as the env declares them
    (``slam_gym.recorded.MRCLAM_SCENARIO``): field of view r <= 8.6 m, |bearing| <= 0.6 rad; p_D = 0.5 (1 - r / 8.6)
    (measured: about 0.45 near the robot to 0.05 at 8 m); R = diag(0.25 m, 0.015 rad)^2; Q_u = diag(0.15 m/s,
    0.5 rad/s)^2 per 100 Hz command sample. lambda_c is the env's (the data's own false returns, other robots and
    misread barcodes, 0.27-0.48 per image by robot, spread over the field of view): it differs by robot, so the preset
    leaves it to ``env_models`` (with ``env_models=False`` give ``clutter_intensity``). Everything else stays at the
    filter's defaults; none of it was chosen by a result on the data.
"""

from __future__ import annotations

import math
from types import MappingProxyType

__all__ = ["SETTINGS_PRESETS", "VICTORIA_PARK", "MRCLAM", "preset"]

#: PHD-SLAM 3.0's Victoria Park settings (module docstring)
VICTORIA_PARK = MappingProxyType({
    "max_range": 50.0,
    "half_fov": math.radians(85.0),
    "p_detect": 0.7,
    "p_detect_model": "linear",
    "measurement_noise_std": (1.0, math.radians(1.0)),
    "control_noise_std": (1.0, math.radians(4.0)),
    "clutter_intensity": 5.0 / ((170.0 / 360.0) * math.pi * 50.0**2),
    "map_weight": 0.09,
    "merge_threshold": 10.0,
    "range_buffer": 5.0,
    "angle_buffer": math.radians(5.0),
    "resample_ess_threshold": 1.0,
})

#: the MRCLAM camera's settings (module docstring)
MRCLAM = MappingProxyType({
    "max_range": 8.6,
    "half_fov": 0.6,
    "p_detect": 0.5,
    "p_detect_model": "linear",
    "measurement_noise_std": (0.25, 0.015),
    "control_noise_std": (0.15, 0.5),
})

#: preset name -> PhdSettings values
SETTINGS_PRESETS = MappingProxyType({
    "synthetic": MappingProxyType({}),
    "victoria-park": VICTORIA_PARK,
    "mrclam": MRCLAM,
})


def preset(name: str) -> dict:
    """The :class:`~agents.phd.filter.PhdSettings` values of a preset (a new dict); an unknown name is a ValueError
    that lists the known ones."""
    if name not in SETTINGS_PRESETS:
        raise ValueError(f"unknown PHD settings preset {name!r}; known: {sorted(SETTINGS_PRESETS)}")
    return dict(SETTINGS_PRESETS[name])
