"""How far the default path (``kernels="auto"``: the compiled kernels where numba imports) and the numpy reference
(``kernels="numpy"``) agree over whole episodes (a check, not a test).

Runs each agent on each simulated MDA env for seeds 0..N-1 under both settings, through
:func:`slam_gym.evaluation.run_episode` (which hands truth to an agent with ``uses_truth`` only), and records, per
(env, agent): the episodes whose decisions are identical at every step, the largest difference of the final state
mean, and the largest difference of the metric columns. The kernels agree with the reference to rounding at each step
(``tests/test_kernels*.py``); this measures how often rounding tips a decision over a whole episode. Writes
``kernel_agreement.csv`` and ``kernel_agreement.md``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from . import Entry
from .common import FlattenLists, agents_arg, markdown_table, one_blas_thread, positive_int, write_csv, write_markdown

__all__ = ["ENTRY", "run", "episode", "ENVS"]

ENVS = ("SlamGym/MdaCircle-v0", "SlamGym/MdaDense-v0", "SlamGym/MdaDynamic-v0")


def episode(env_id: str, agent: str, seed: int, steps: int | None, kernels: str):
    """(decisions of every step, final state mean, episode metrics) of one seeded episode."""
    import gymnasium as gym

    from .. import registry
    from ..evaluation import run_episode

    kwargs = {"kernels": kernels} | ({"episode_steps": steps} if steps else {})
    env = gym.make(env_id, **kwargs).unwrapped
    decisions: list[np.ndarray] = []
    run_episode(env, registry.make(agent), seed, on_step=lambda rec: decisions.append(rec.decisions.copy()))
    return decisions, env.backend.x.copy(), env.episode_metrics()


def _steps(text: str) -> int:
    import argparse

    if not text.isdigit() or int(text) < 2:
        raise argparse.ArgumentTypeError(f"must be an integer >= 2, got {text!r}")
    return int(text)


def add_options(p) -> None:
    p.add_argument("--episodes", type=positive_int, default=None, help="seeds 0 .. episodes-1")
    p.add_argument("--steps", type=_steps, default=None, help="episode length (default: each env's own)")
    p.add_argument("--agents", type=agents_arg, nargs="+", action=FlattenLists, default=None,
                   help="agent names (default: oracle nn jcbb mda; with --quick: nn)")


def run(out_dir: Path, quick: bool, *, command: str | None = None, episodes: int, steps, agents) -> dict:
    from ..kernels import load as load_kernels

    if load_kernels("auto").name != "numba":
        print("kernels='auto' runs the numpy reference here (numba does not import): both sides are the reference",
              file=sys.stderr)
    names = list(agents or (["nn"] if quick else ["oracle", "nn", "jcbb", "mda"]))
    if steps is None and quick:
        steps = 6
    rows = []
    with one_blas_thread():
        for env_id in ENVS:
            for agent in names:
                same, dx, dm = 0, 0.0, 0.0
                for seed in range(episodes):
                    da, xa, ma = episode(env_id, agent, seed, steps, "numpy")
                    db, xb, mb = episode(env_id, agent, seed, steps, "auto")
                    if len(da) == len(db) and all(np.array_equal(p, q) for p, q in zip(da, db)):
                        same += 1
                        dx = max(dx, float(np.max(np.abs(xa - xb))))
                    for key, value in ma.items():
                        a, b = float(value), float(mb[key])
                        if np.isnan(a) != np.isnan(b) or (np.isinf(a) or np.isinf(b)) and a != b:
                            dm = np.inf  # one side has no value (or an infinite one) where the other has another
                        elif np.isfinite(a):
                            dm = max(dm, abs(a - b))
                name = env_id.removeprefix("SlamGym/").removesuffix("-v0")
                rows.append(dict(env=name, agent=agent, episodes=episodes, identical=same, max_dx=dx,
                                 max_metric_diff=dm))
                print(f"{name:<24}{agent:<8}{f'{same}/{episodes}':>10}{dx:>11.1e}{dm:>17.1e}", file=sys.stderr,
                      flush=True)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "kernel_agreement.csv", rows)
    table = markdown_table(["env", "agent", "identical episodes", "max abs state difference", "max metric difference"],
                           [[r["env"], r["agent"], f"{r['identical']}/{r['episodes']}", f"{r['max_dx']:.1e}",
                             f"{r['max_metric_diff']:.1e}"] for r in rows])
    length = "each env's own length" if steps is None else f"{steps} steps"
    body = (f"# The default path (kernels='auto', here {load_kernels('auto').name}) against the numpy reference over "
            f"whole episodes\n\nSeeds 0-{episodes - 1}, {length}; an episode is "
            "identical when every step's decisions are (kernel_agreement.csv).\n\n" + table + "\n")
    write_markdown(out / "kernel_agreement.md", body, command or "")
    print(body)
    return {"rows": rows}


ENTRY = Entry(name="kernels", kind="bench", run=run, add_options=add_options, has_plot=False,
              description="whether the default kernels play the same episodes as the numpy reference (decisions, "
                          "state, metrics)",
              sizes={"episodes": (5, 1)})
