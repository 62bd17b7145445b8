"""The env's inner loops behind one interface: a readable numpy reference and the same arithmetic compiled by numba.

``gym.make(env_id, kernels=...)`` picks the implementation:

- ``"auto"`` (the default): the compiled kernels where numba imports (a core dependency), else the numpy reference
  with one warning per process;
- ``"numpy"``: :mod:`slam_gym.kernels.reference`, each equation written once in plain numpy: the specification the
  compiled kernels are tested against;
- ``"numba"``: the compiled kernels, an ImportError where numba is missing.

Either choice is an object with the same functions (:data:`FUNCTIONS`), which the back-end, the simulator, the
observation encoder and the env call without knowing which they hold:

- ``pairs``: the association problem's per-pair arrays (:mod:`slam_gym.kernels.pairs` compiles the common case: every
  pending measurement from the current pose, the range-bearing sensor);
- ``encode``: the observation's padded arrays;
- ``update_full``, ``update_schmidt``, ``predict_cov``: the EKF update (full gain, Schmidt gain) and the prediction's
  covariance (:mod:`slam_gym.kernels.ekf`);
- ``common_frame``: the simulator's common frame (:mod:`slam_gym.kernels.sim`);
- ``resolve_codes``: the env's rules that turn a Gym action into decisions (:mod:`slam_gym.kernels.resolve`);
- ``score``: the scoring of decisions against truth (:mod:`slam_gym.kernels.scoring`).

Where a compiled kernel does not cover a case (pose clones or another sensor model for ``pairs``), the compiled object
hands it to the reference, so every case has one numpy definition.

What to expect from the choice:

- The same seed gives the same episode, with either implementation.
- The worlds are the same: the simulator's frames, the action rules and the scoring are bit for bit the reference's.
- The filter agrees with the reference to rounding (the tests compare single steps to 1e-12 and whole episodes to
  1e-8), not bit for bit: the kernels sum in their own order. A difference in the last bits could in principle tip a
  gate or a tie in a long episode, after which the episodes go their own ways; ``slam-gym bench kernels`` counts how
  often.
- The first call in a fresh install compiles the kernels (seconds; numba caches the result on disk, so later
  processes load it).
"""

from __future__ import annotations

import warnings
from types import SimpleNamespace

from .reference import NOT_POSITIVE_DEFINITE

__all__ = ["KERNELS", "FUNCTIONS", "NOT_POSITIVE_DEFINITE", "Kernels", "load", "select"]

#: the accepted values of the env's ``kernels`` argument
KERNELS = ("auto", "numpy", "numba")

#: the functions every implementation provides
FUNCTIONS = ("pairs", "encode", "update_full", "update_schmidt", "predict_cov", "common_frame", "resolve_codes",
             "score")



class Kernels(SimpleNamespace):
    """One implementation of :data:`FUNCTIONS`, and its ``name`` ("numpy" or "numba"). Pickled and copied as a
    reference to :func:`load` of that name, so that an env holding it pickles like any other."""

    def __reduce__(self):
        return load, (self.name,)


_loaded: dict[str, Kernels] = {}
_warned = False


def _reference() -> Kernels:
    from . import reference

    return Kernels(name="numpy", **{f: getattr(reference, f) for f in FUNCTIONS})


def _compiled() -> Kernels:
    from . import compiled

    return Kernels(name="numba", **{f: getattr(compiled, f) for f in FUNCTIONS})


def load(kernels: str = "auto") -> Kernels:
    """The implementation named by ``kernels`` (one of :data:`KERNELS`), loaded once per process.

    Raises ValueError for any other value, and ImportError (saying what to install) for ``"numba"`` where numba does
    not import. ``"auto"`` falls back to the reference with a RuntimeWarning, once per process.
    """
    global _warned
    if not isinstance(kernels, str) or kernels not in KERNELS:
        raise ValueError(f"kernels must be one of {list(KERNELS)}, got {kernels!r}")
    if kernels == "auto":
        if "auto" not in _loaded:
            try:
                _loaded["auto"] = load("numba")
            except ImportError as e:
                _loaded["auto"] = load("numpy")
                if not _warned:
                    _warned = True
                    warnings.warn(f"kernels='auto': numba does not import ({e}), so the env runs the numpy "
                                  "reference (slower, the same episodes to rounding); pip install numba",
                                  RuntimeWarning, stacklevel=2)
        return _loaded["auto"]
    if kernels not in _loaded:
        if kernels == "numba":
            try:
                import numba  # noqa: F401
            except ImportError as e:
                raise ImportError(f'kernels="numba" needs numba, which does not import ({e}): pip install numba '
                                  '(a dependency of slam-gym), or kernels="numpy"') from e
            _loaded[kernels] = _compiled()
        else:
            _loaded[kernels] = _reference()
    return _loaded[kernels]


def select(kernels=None) -> Kernels:
    """The implementation for the ``kernels`` argument of the lower-level pieces (the back-end, the simulator,
    :func:`slam_gym.observation.encode_observation`): None -> :func:`load` ``("auto")``, a name -> :func:`load` of
    it, a :class:`Kernels` object -> itself; anything else raises ValueError."""
    if isinstance(kernels, Kernels):
        return kernels
    if kernels is None:
        return load("auto")
    if isinstance(kernels, str):
        return load(kernels)
    raise ValueError(f"kernels must be one of {list(KERNELS)} (or None), got {kernels!r}")
