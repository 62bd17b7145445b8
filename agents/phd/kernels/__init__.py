"""Compiled kernels of the PHD-SLAM filter: ``PhdSlam(settings, kernels="numba")``; the default ``"auto"`` takes
them where numba imports.

The numpy functions of :mod:`agents.phd.gmphd`, :mod:`agents.phd.proposal` and :func:`agents.phd.motion.predict_pose`
are the reference: each equation of the filter written once, in plain numpy. The kernels evaluate the same
equations as numba loops, one (component, measurement) pair or one hypothesis at a time, behind the same
interfaces:

- :mod:`agents.phd.kernels.motion`: the pose prediction with the velocity model (step a) and whether its
  covariance factorises;
- :mod:`agents.phd.kernels.gmphd`: births (a), the detection probability, the GM-PHD update (f), pruning and
  merging, the activity marking (g);
- :mod:`agents.phd.kernels.proposal`: the cost matrix (b), the reduction and bounds around Murty's ranking (c), the
  partitioned IPL (d), the mixture weights, the mixture itself and the sampling with its weight correction (e).

Murty's ranking runs scipy's assignment solver on either path, and anything outside what a kernel covers
(another motion model, the joint IPL update) takes the numpy path. The two paths agree to rounding, not bit for
bit: a kernel sums in its own order where numpy hands products to BLAS (the tests compare whole episodes).

Rules of ``kernels``: ``"numpy"`` the reference; ``"numba"`` the kernels (ImportError, saying what to install,
where numba does not import); ``"auto"`` the kernels where numba imports, else the reference with one warning.
"""

from __future__ import annotations

import warnings
from types import SimpleNamespace

__all__ = ["KERNELS", "STEPS", "load"]

#: the accepted values of ``kernels``
KERNELS = ("auto", "numpy", "numba")
#: the filter's steps that a kernel set provides, by the names of the numpy reference functions
STEPS = ("predict_pose", "is_pd", "birth_components", "detection_probability", "association_log_likelihoods",
         "rank_hypotheses", "ipl_moments", "mixture_log_weights", "mixture_density", "sample_importance",
         "phd_update", "prune_and_merge", "update_activity")

_loaded: dict[str, SimpleNamespace] = {}


def _numpy() -> SimpleNamespace:
    from agents.phd import _numerics, gmphd, motion, proposal

    mods = (motion, _numerics, gmphd, proposal)
    return SimpleNamespace(name="numpy", **{s: next(getattr(m, s) for m in mods if hasattr(m, s)) for s in STEPS})


def _numba() -> SimpleNamespace:
    from agents.phd.kernels import gmphd, motion, proposal

    mods = (motion, gmphd, proposal)
    return SimpleNamespace(name="numba", **{s: next(getattr(m, s) for m in mods if hasattr(m, s)) for s in STEPS})


def load(kernels: str = "auto") -> SimpleNamespace:
    """The filter's step functions (:data:`STEPS`, plus ``name``: ``"numpy"`` or ``"numba"``) for ``kernels``.

    Raises ValueError for a value outside :data:`KERNELS`, ImportError for ``"numba"`` without numba.
    """
    if not isinstance(kernels, str) or kernels not in KERNELS:
        raise ValueError(f"kernels must be one of {list(KERNELS)}, got {kernels!r}")
    if kernels == "auto":
        try:
            return load("numba")
        except ImportError as e:
            if "numpy" not in _loaded:
                warnings.warn(f"PHD-SLAM runs its numpy reference: numba does not import ({e})", RuntimeWarning,
                              stacklevel=2)
            return load("numpy")
    if kernels not in _loaded:
        if kernels == "numba":
            try:
                import numba  # noqa: F401
            except ImportError as e:
                raise ImportError(f'kernels="numba" needs numba, which does not import ({e}): pip install numba '
                                  f'(or kernels="numpy")') from e
            _loaded[kernels] = _numba()
        else:
            _loaded[kernels] = _numpy()
    return _loaded[kernels]
