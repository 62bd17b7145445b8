"""numba kernel of the simulator's common frame (``kernels="numba"``).

:func:`common_frame` is :func:`slam_gym.kernels.reference.common_frame`, the simulator's frame in its common case
(no moving object, noise added after the detection draw), on random draws made by the caller from the env's
generator. Every value is computed by the same floating-point operations in the same order, so the frames, and so
the worlds an episode sees, are identical under either setting (tested).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_TWO_PI = 2.0 * math.pi


@njit(cache=True, error_model="numpy")
def common_frame(z_view, in_view, kept, noise, sigma, u, max_range, half_fov, area, perm, clutter_origin):
    """The frame's returns and their origins, in the order ``perm``.

    z_view (v, 2) true range-bearing of the landmarks in view, in_view (v,) their indices, kept (v,) bool detected,
    noise (k, 2) standard normal draws for the k kept returns, sigma (2,) noise std, u (c, 2) uniform draws of the
    clutter (range, bearing), ``area``: clutter uniform in area (else in range), perm (k + c,) the shuffle,
    clutter_origin: the origin code of clutter. Ranges are folded positive and bearings wrapped to [-pi, pi).
    """
    n_kept = noise.shape[0]
    n = n_kept + u.shape[0]
    z = np.empty((n, 2))
    org = np.empty(n, np.int64)
    k = 0
    for i in range(kept.shape[0]):
        if kept[i]:
            z[k, 0] = z_view[i, 0] + sigma[0] * noise[k, 0]
            z[k, 1] = z_view[i, 1] + sigma[1] * noise[k, 1]
            org[k] = in_view[i]
            k += 1
    for j in range(u.shape[0]):
        z[k + j, 0] = max_range * math.sqrt(u[j, 0]) if area else max_range * u[j, 0]
        z[k + j, 1] = half_fov * (2.0 * u[j, 1] - 1.0)
        org[k + j] = clutter_origin
    z_out = np.empty((n, 2))
    org_out = np.empty(n, np.int64)
    for i in range(n):
        p = perm[i]
        z_out[i, 0] = abs(z[p, 0])
        z_out[i, 1] = (z[p, 1] + math.pi) % _TWO_PI - math.pi
        org_out[i] = org[p]
    return z_out, org_out
