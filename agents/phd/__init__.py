"""Building blocks of the PHD-SLAM family (PHD-SLAM 1.0, 2.0b, 3.0).

Kaltiokallio, Hostettler, Yi, Kim, Talvitie, Särkkä, "A Multihypotheses Importance Density for SLAM in Cluttered
Scenarios", IEEE T-RO 40, 2024 (``../shared/papers/phd-slam-3-kaltiokallio-2024.md``), with the reference
implementation's choices recorded in ``../shared/specs/phd-slam-3.md``.

Modules
-------
murty      Murty's ranked assignment (spec step c)
gmphd      the GM-PHD map of one particle: birth, update, pruning and merging, activity, map estimate (a, f, g, h)
proposal   cost matrix, partitioned IPL moments, the multi-hypothesis importance density and its weights (b, d, e)
resampling effective sample size and systematic resampling (i)
motion     the pose prediction (a)
filter     ``PhdSlam`` and ``PhdSettings``: the whole filter for N particles (a-i)
kernels    numba kernels of the steps above behind the same interfaces (the default where numba imports)
"""

from agents.phd.filter import VARIANTS, PhdSettings, PhdSlam
from agents.phd.gmphd import GaussianMixtureMap
from agents.phd.murty import murty

__all__ = ["PhdSlam", "PhdSettings", "VARIANTS", "GaussianMixtureMap", "murty"]
