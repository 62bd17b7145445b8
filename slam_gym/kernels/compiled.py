"""The compiled implementation (``kernels="numba"``): the functions of :mod:`slam_gym.kernels.reference`, with the
same signatures, through the numba kernels of :mod:`~slam_gym.kernels.pairs`, :mod:`~slam_gym.kernels.ekf`,
:mod:`~slam_gym.kernels.sim`, :mod:`~slam_gym.kernels.resolve` and :mod:`~slam_gym.kernels.scoring`.

``pairs`` is compiled for its common case (at least one measurement and one landmark, every measurement from the
current pose, the range-bearing sensor); any other case is the reference's.
"""

from __future__ import annotations

import numpy as np

from ..models import RangeBearingSensor
from . import ekf, reference, resolve, scoring, sim
from . import pairs as _pairs

__all__ = ["pairs", "encode", "update_full", "update_schmidt", "predict_cov", "common_frame", "resolve_codes",
           "score"]

encode = _pairs.encode
update_full = ekf.update_full
update_schmidt = ekf.update_schmidt
predict_cov = ekf.predict_cov
common_frame = sim.common_frame
resolve_codes = resolve.resolve_codes
score = scoring.score


def pairs(sensor_model, x, P, lm_idx, pz, z_pose_index, R):
    """:func:`slam_gym.kernels.reference.pairs`, compiled where every measurement is from the current pose (state
    entries 0-2) and the sensor is :class:`~slam_gym.models.RangeBearingSensor`."""
    if (pz.shape[0] and lm_idx.shape[0] and type(sensor_model) is RangeBearingSensor
            and not np.count_nonzero(z_pose_index[:, 0])):
        return _pairs.pairs_current(x, P, lm_idx, pz, R)
    return reference.pairs(sensor_model, x, P, lm_idx, pz, z_pose_index, R)
