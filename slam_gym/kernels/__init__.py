"""Optional compiled kernels for the env's inner loops: ``gym.make(env_id, kernels="numba")``.

The default, ``kernels="numpy"``, runs the numpy code of :mod:`slam_gym.backend` and :mod:`slam_gym.env`, which
made every figure the README quotes. ``kernels="numba"`` (``pip install "slam-gym[numba]"``) runs the same
arithmetic as loops compiled by numba where the step spends its time on many tiny numpy calls:

- :mod:`slam_gym.kernels.pairs`: the association problem's pairs (every pending measurement from the current
  pose, the range-bearing sensor) and the observation;
- :mod:`slam_gym.kernels.ekf`: the EKF update (the full-gain Joseph update and the Schmidt update of tentative
  landmarks, from the current pose or pose clones, any sensor model) and the covariance propagation of the
  prediction (the motion model itself stays numpy);
- :mod:`slam_gym.kernels.sim`: the simulator's common frame (no moving object, noise before thinning), on draws
  made from the env's generator in the numpy code's order;
- :mod:`slam_gym.kernels.resolve`: the env's rules that turn a Gym action into decisions;
- :mod:`slam_gym.kernels.scoring`: the scoring of decisions against truth.

Anything outside what a kernel covers (another sensor model or pose clones for the pairs, moving objects in the
simulator) takes the numpy path.

What to expect from the switch:

- The same seed gives the same episode, with either setting.
- The worlds are the same: the simulator's frames, the action rules and the scoring are bit for bit the numpy
  code's.
- The filter agrees with the numpy code to rounding (the tests compare single steps to 1e-12 and whole episodes
  to 1e-8), not bit for bit: the kernels sum in their own order, where numpy hands small products to BLAS. A
  difference in the last bits could in principle tip a gate or a tie somewhere in a long episode, after which the
  episodes would go their own ways; ``slam-gym bench kernels`` counts how often (none in 120 episodes when it
  was written). Figures meant to be compared with published ones (the leaderboard, the reproductions) use the
  default.
- The first call in a process compiles the kernels (a few seconds; numba caches the result on disk, so later
  processes load it).
"""

from __future__ import annotations

from types import SimpleNamespace

#: the accepted values of the env's ``kernels`` argument
KERNELS = ("numpy", "numba")

class _Kernels(SimpleNamespace):
    """The kernel modules, by name; pickled and copied as a reference to :func:`load` (an env holding them can be
    pickled or deep-copied like one on the numpy path)."""

    def __reduce__(self):
        return load, ("numba",)


_loaded: _Kernels | None = None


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
            raise ImportError(f'kernels="numba" needs numba, which does not import ({e}): pip install '
                              f'"slam-gym[numba]" (or kernels="numpy")') from e
        from . import ekf, pairs, resolve, scoring, sim

        _loaded = _Kernels(ekf=ekf, pairs=pairs, resolve=resolve, scoring=scoring, sim=sim)
    return _loaded


def select(kernels) -> SimpleNamespace | None:
    """The kernels object for the ``kernels`` argument of the lower-level pieces (the back-end, the simulator,
    :func:`slam_gym.observation.encode_observation`): None or ``"numpy"`` -> None, ``"numba"`` -> :func:`load`
    ``("numba")``, and that object itself; anything else raises ValueError."""
    if kernels is None or isinstance(kernels, _Kernels):
        return kernels
    if isinstance(kernels, str):
        return load(kernels)
    raise ValueError(f"kernels must be one of {list(KERNELS)} (or None), got {kernels!r}")
