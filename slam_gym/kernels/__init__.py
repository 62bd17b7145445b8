"""Optional compiled kernels for the env's inner loops: ``gym.make(env_id, kernels="numba")``.

The default, ``kernels="numpy"``, runs the numpy code of :mod:`slam_gym.backend` and :mod:`slam_gym.env`, which
made every figure the README quotes. ``kernels="numba"`` (``pip install "slam-gym[numba]"``) runs the same
arithmetic as loops compiled by numba where the step spends its time on many tiny numpy calls:

- :mod:`slam_gym.kernels.pairs`: the association problem's pairs and the observation;
- :mod:`slam_gym.kernels.ekf`: the EKF update (the full-gain Joseph update and the Schmidt update of tentative
  landmarks, from the current pose or pose clones, any sensor model) and the covariance propagation of the
  prediction (the motion model itself stays numpy).

Anything outside what a kernel covers (another sensor model or pose clones for the pairs, a measurement pair the
kernel does not handle) takes the numpy path.

What to expect from the switch:

- The same seed gives the same episode, with either setting.
- The two settings agree to rounding (the tests compare them to 1e-12 on every kind of step), not bit for bit:
  the kernels sum in their own order, where numpy hands small products to BLAS. Over a long episode a difference
  in the last bits can, rarely, tip a gate or a tie, after which the episodes go their own ways. Figures meant
  to be compared with published ones (the leaderboard, the reproductions) therefore use the default, and a run
  records which setting it used.
- The first call in a process compiles the kernels (a few seconds; numba caches the result on disk, so later
  processes load it).
"""

from __future__ import annotations

from types import SimpleNamespace

#: the accepted values of the env's ``kernels`` argument
KERNELS = ("numpy", "numba")

_loaded: SimpleNamespace | None = None


def load(kernels: str) -> SimpleNamespace | None:
    """The compiled kernels for ``kernels="numba"``, None for ``"numpy"``.

    Raises ValueError for any other value and ImportError (saying what to install) when numba is missing.
    """
    global _loaded
    if not isinstance(kernels, str) or kernels not in KERNELS:
        raise ValueError(f"kernels must be one of {list(KERNELS)}, got {kernels!r}")
    if kernels == "numpy":
        return None
    if _loaded is None:
        try:
            import numba  # noqa: F401
        except ImportError as e:
            raise ImportError('kernels="numba" needs numba: pip install "slam-gym[numba]" (or kernels="numpy")') from e
        from . import ekf, pairs

        _loaded = SimpleNamespace(pairs=pairs, ekf=ekf)
    return _loaded
