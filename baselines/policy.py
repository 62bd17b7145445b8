"""The choice of the learned agents' forward (``kernels``), as the env's kernels (:mod:`slam_gym.kernels`) are
chosen: the numpy reference :class:`baselines.fast.NumpyPolicy`, or :class:`baselines.compiled.CompiledPolicy`, which
evaluates the reference's folded weights with numba kernels.

- ``"auto"`` (the default): the compiled forward where numba imports (a core dependency), else the reference with
  one warning per process;
- ``"numpy"``: the reference, each equation written once in numpy;
- ``"numba"``: the compiled forward, an ImportError where numba is missing.

Both give the same logits to float32 rounding and so the same decisions (tests/baselines/test_compiled.py). The first
call in a fresh install compiles the kernels (seconds; numba caches the result on disk, so later processes load it).
"""

from __future__ import annotations

import warnings

from .fast import NumpyPolicy
from .network import NetConfig

__all__ = ["KERNELS", "make_policy"]

#: the accepted values of ``kernels``
KERNELS = ("auto", "numpy", "numba")


_warned = False


def make_policy(cfg: NetConfig, state_dict: dict, kernels: str = "auto"):
    """The forward of a network for playing: :class:`NumpyPolicy` (``kernels="numpy"``, the reference) or
    :class:`baselines.compiled.CompiledPolicy` (``"numba"``: its folded weights through numba kernels, the same
    logits to float32 rounding); ``"auto"``: the compiled one where numba imports, else the reference with a
    RuntimeWarning, once per process.

    Raises ValueError for ``kernels`` outside :data:`KERNELS` (nothing is built), ImportError for ``"numba"`` where
    numba does not import.
    """
    global _warned
    if not isinstance(kernels, str) or kernels not in KERNELS:
        raise ValueError(f"kernels must be one of {list(KERNELS)}, got {kernels!r}")
    ref = NumpyPolicy(cfg, state_dict)
    if kernels == "numpy":
        return ref
    try:
        import numba  # noqa: F401
    except ImportError as e:
        if kernels == "numba":
            raise ImportError(f'kernels="numba" needs numba, which does not import ({e}): pip install numba '
                              '(a dependency of slam-gym), or kernels="numpy"') from e
        if not _warned:
            _warned = True
            warnings.warn(f"kernels='auto': numba does not import ({e}), so the learned agents run the numpy forward "
                          "(slower, the same decisions); pip install numba", RuntimeWarning, stacklevel=2)
        return ref
    from .compiled import CompiledPolicy

    return CompiledPolicy(ref)
