"""``slam-gym bench-training`` (``python -m baselines.bench_training``): training speed of MaskablePPO with the shipped policy (``baselines.ppo.MaskableAssociationPolicy``): env steps
per second of a whole run (rollouts and updates together), and CPU time per env step.

Each configuration builds the model (:func:`baselines.ppo.build_ppo`) from the env's ``ppo.yml`` hyperparameters,
with ``total_timesteps`` and the configuration's distribution and vectorised-env kind replacing theirs, and times
``model.learn`` alone (building the model and starting the env processes are not counted). CPU time is this
process's ``time.process_time`` plus the env worker processes' user + system time (``/proc/PID/stat``, read before
and after ``learn`` while they live), so it counts all the work, wherever it ran. A configuration is
``DISTRIBUTION/VEC_ENV``: ``batched`` or ``per_slot`` (sb3-contrib's one Categorical per slot), ``subproc`` or
``dummy``. Needs the ``learn`` extra. It lives in ``baselines`` (a ``slam_gym.commands`` entry point), not among
the ``slam-gym bench`` entries, because the harness imports no baselines.
"""

from __future__ import annotations

import time
from pathlib import Path

import argparse
import shlex
import sys

from slam_gym.reproduce.common import markdown_table, one_blas_thread, parse_kv, write_markdown

__all__ = ["run", "time_training", "parse_config", "cli"]

DEFAULT_STEPS = 2048

TARGET_STEPS_PER_S = 200.0  # issue 17: a whole MaskablePPO run with the shipped policy on the 2-core machine


def parse_config(text: str) -> tuple[str, str]:
    """``"batched/subproc"`` -> ``("batched", "subproc")``; a ValueError naming the bad part otherwise."""
    from .ppo import DISTRIBUTIONS, VEC_ENVS

    dist, sep, vec = text.partition("/")
    if not sep or dist not in DISTRIBUTIONS or vec not in VEC_ENVS:
        raise ValueError(f"--configs: {text!r} is not DISTRIBUTION/VEC_ENV with DISTRIBUTION in {DISTRIBUTIONS} "
                         f"and VEC_ENV in {VEC_ENVS}")
    return dist, vec


def _process_cpu(pid: int) -> float:
    """User + system CPU seconds of a live process (Linux ``/proc/PID/stat``; NaN where there is none)."""
    import os

    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _workers_cpu(venv) -> float:
    """CPU seconds of the env worker processes so far (0 with envs in this process)."""
    inner = getattr(venv, "venv", venv)
    return float(sum(_process_cpu(p.pid) for p in getattr(inner, "processes", [])))


def time_training(env_id: str, steps: int, distribution: str, vec_env: str, env_kwargs: dict | None = None,
                  n_envs: int | None = None, seed: int = 0) -> dict:
    """One timed ``model.learn(steps)``: wall and CPU seconds, env steps per second and CPU ms per step."""
    import torch

    from .ppo import PPOConfig, build_ppo
    from .train import load_hyperparams

    hp = load_hyperparams("ppo", env_id)
    hp.update(total_timesteps=steps, vec_env=vec_env, eval_every=0)
    if env_kwargs:
        hp["env_kwargs"] = {**hp.get("env_kwargs", {}), **env_kwargs}
    if n_envs:
        hp["n_envs"] = n_envs
    cfg = PPOConfig.from_dict(hp)
    torch.set_num_threads(1)
    model = build_ppo(env_id, cfg, seed=seed, distribution=distribution)
    venv = model.get_env()
    workers0 = _workers_cpu(venv)
    cpu0, t0 = time.process_time(), time.perf_counter()
    model.learn(steps)
    wall = time.perf_counter() - t0
    cpu_main = time.process_time() - cpu0
    cpu_workers = _workers_cpu(venv) - workers0
    done = int(model.num_timesteps)
    venv.close()
    cpu = cpu_main + cpu_workers
    return {"config": f"{distribution}/{vec_env}", "n_envs": cfg.n_envs, "env_steps": done, "wall_s": wall,
            "cpu_s": cpu, "cpu_main_s": cpu_main, "cpu_workers_s": cpu_workers, "steps_per_s": done / wall, "cpu_ms_per_step": 1000.0 * cpu / done}


def add_options(p) -> None:
    p.add_argument("--env", default="SlamGym/MdaCircle-v0", help="env id with an entry in baselines/hyperparams/ppo.yml")
    p.add_argument("--steps", type=int, default=DEFAULT_STEPS, help=f"env steps per configuration ({DEFAULT_STEPS})")
    p.add_argument("--configs", nargs="+", default=["batched/subproc", "batched/dummy", "per_slot/dummy"],
                   help="DISTRIBUTION/VEC_ENV, each timed in turn")
    p.add_argument("--n-envs", type=int, default=None, help="envs (default: the YAML's)")
    p.add_argument("--env-kwarg", action="append", default=None, metavar="KEY=VALUE", help="scenario parameter")
    p.add_argument("--out", type=Path, default=Path("results/bench-training"), help="output folder")


def run(out_dir: Path, *, command: str | None = None, env, steps, configs, n_envs, env_kwarg) -> dict:
    import os

    import pandas as pd

    parsed = [parse_config(c) for c in configs]
    env_kwargs = parse_kv(env_kwarg or [], "--env-kwarg")
    rows = []
    with one_blas_thread():
        for dist, vec in parsed:
            rows.append(time_training(env, steps, dist, vec, env_kwargs, n_envs))
            print(rows[-1], flush=True)
    df = pd.DataFrame(rows)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "bench_training.csv", index=False)
    table = markdown_table(
        ["configuration", "envs", "env steps", "wall [s]", "steps/s (target >= 200)", "CPU [s] (main + workers)",
         "CPU ms / step"],
        [[r.config, r.n_envs, r.env_steps, f"{r.wall_s:.1f}", f"{r.steps_per_s:.0f}",
          f"{r.cpu_s:.1f} ({r.cpu_main_s:.1f} + {r.cpu_workers_s:.1f})", f"{r.cpu_ms_per_step:.2f}"]
         for r in df.itertuples()])
    load = os.getloadavg()
    body = (f"# MaskablePPO training speed: {env}\n\nThe shipped policy (MaskableAssociationPolicy), the env's ppo.yml "
            f"hyperparameters, {steps} env steps per configuration, one torch and BLAS thread per process, "
            f"{os.cpu_count()} CPUs, load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} at the end "
            f"(bench_training.csv). Target: >= {TARGET_STEPS_PER_S:.0f} env steps/s on 2 cores.\n\n{table}\n")
    write_markdown(out / "bench_training.md", body, command or "")
    print(body)
    return {"table": df}


def cli(argv: list[str], prog: str = "slam-gym bench-training") -> int:
    """The command line: parse ``argv`` and run (the ``slam_gym.commands`` entry point)."""
    p = argparse.ArgumentParser(prog=prog, description="MaskablePPO env steps per second with the shipped policy "
                                "(rollouts + updates) and CPU time per step")
    add_options(p)
    args = p.parse_args(argv)
    if args.steps < 1:
        p.error(f"--steps: must be an integer >= 1, got {args.steps}")
    try:
        for c in args.configs:
            parse_config(c)
    except ValueError as exc:
        p.error(str(exc))
    run(args.out, command=prog + " " + " ".join(shlex.quote(a) for a in argv), env=args.env, steps=args.steps,
        configs=args.configs, n_envs=args.n_envs, env_kwarg=args.env_kwarg)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(cli(sys.argv[1:], prog="python -m baselines.bench_training"))
