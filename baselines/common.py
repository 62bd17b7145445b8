"""Shared training plumbing (torch): making the envs, stacking observations, the greedy held-out evaluation,
the CSV log."""

from __future__ import annotations

import csv
import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, ClassVar, Iterable

import gymnasium as gym
import numpy as np
import torch

from .features import RivalFeatureWrapper
from .network import AssociationNet, obs_to_torch

__all__ = ["make_env", "stack_obs", "trim", "evaluate_net", "CsvLog", "Hyperparameters", "TrainingConfig", "positive_int",
           "positive_number", "unit_interval", "EVAL_SEED_BASE",
           "TRAIN_SEED_LIMIT", "TEST_SEEDS"]

#: training episodes use seeds below this
TRAIN_SEED_LIMIT = 10_000
#: the held-out test seeds of the reported comparisons (never used in training or for choosing a checkpoint)
TEST_SEEDS = range(10_000, 10_050)
#: the evaluations logged during training use seeds from here (validation; no checkpoint is chosen by them)
EVAL_SEED_BASE = 20_000


class Hyperparameters:
    """What the training configs (frozen dataclasses) share: :meth:`from_dict`, which refuses unknown keys, and
    :meth:`require`, the field checks of their ``__post_init__`` (a ValueError naming the field)."""

    algo: ClassVar[str]  #: the algorithm's name in messages

    @classmethod
    def from_dict(cls, d: dict):
        valid = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - valid)
        if unknown:
            raise ValueError(f"unknown {cls.algo} hyperparameter(s) {unknown}; valid: {sorted(valid)}")
        return cls(**d)

    def require(self, names: Iterable[str], ok: Callable[[object], bool], what: str) -> None:
        """Refuse the first of ``names`` whose value fails ``ok``: ``<Class>.<name>: must be <what>, got <v>``."""
        for name in names:
            v = getattr(self, name)
            if not ok(v):
                raise ValueError(f"{type(self).__name__}.{name}: must be {what}, got {v!r}")


@dataclass(frozen=True)
class TrainingConfig(Hyperparameters):
    """The hyperparameters every training algorithm has (the algorithms' configs add their own after these).

    Attributes
    ----------
    n_envs : envs played side by side
    batch_size : observations per minibatch
    eval_every : env steps between held-out evaluations (0: only at the end)
    eval_episodes : held-out episodes per evaluation (seeds from EVAL_SEED_BASE)
    net : NetConfig fields other than those the env fixes (d_model, n_heads, n_blocks; ignored with an initial
        checkpoint)
    env_kwargs : scenario parameters of the training envs (episode_steps, clutter_density, kernels, ...)
    per_env_kwargs : at most n_envs mappings, added to ``env_kwargs`` env by env (env j takes entry j mod their
        number; an entry's key overrides ``env_kwargs``), for example one MRCLAM robot per env; the logged
        evaluations take them in turn too (episode j: entry j mod their number), so a log kept out of training
        (MRCLAM robot 5) is kept out of them as well. On a recorded log the seed changes nothing but the order of a
        frame's measurements (and any added clutter), so such an evaluation replays the training logs: a fit, not a
        held-out figure. The entries must not change the observation's shape (``max_measurements``,
        ``n_candidates``). Empty (the default): every env has ``env_kwargs``
    """

    n_envs: int = 4
    batch_size: int = 32
    eval_every: int = 5000
    eval_episodes: int = 2
    net: dict = field(default_factory=dict)
    env_kwargs: dict = field(default_factory=dict)
    per_env_kwargs: list = field(default_factory=list)

    def __post_init__(self):
        self.require(("n_envs", "batch_size", "eval_episodes"), positive_int, "an integer >= 1")
        self.require(("eval_every",), lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0,
                     "an integer >= 0")
        self.require(("net", "env_kwargs"), lambda v: isinstance(v, dict), "a mapping")
        self.require(("per_env_kwargs",), lambda v: isinstance(v, list) and all(isinstance(e, dict) for e in v),
                     "a list of mappings")
        self.require(("per_env_kwargs",), lambda v: len(v) <= self.n_envs,
                     f"at most n_envs = {self.n_envs} entries (so that every entry is trained on)")

    def env_kwargs_for(self, j: int) -> dict:
        """The kwargs of training env j (and of held-out episode j): ``env_kwargs`` with ``per_env_kwargs[j mod
        its length]`` added."""
        extra = self.per_env_kwargs[j % len(self.per_env_kwargs)] if self.per_env_kwargs else {}
        return {**self.env_kwargs, **extra}


def positive_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 1


def positive_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0


def unit_interval(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and 0.0 <= v <= 1.0


def make_env(env_id: str, env_kwargs: dict | None = None, expose_truth: bool = False, echo: bool = False) -> gym.Env:
    """The env id with the rival feature added (what the networks read), and the echo feature with ``echo``."""
    import slam_gym  # noqa: F401  (registers the ids)

    return RivalFeatureWrapper(gym.make(env_id, expose_truth=expose_truth, **(env_kwargs or {})), echo=echo)


def stack_obs(obs_list: list[dict]) -> dict:
    """A list of observation dicts as one dict of stacked arrays."""
    return {k: np.stack([o[k] for o in obs_list]) for k in obs_list[0]}


def trim(obs: dict, n: int) -> dict:
    """Keep the first n measurement slots (exact: padded slots never reach the valid ones)."""
    out = {}
    for k, v in obs.items():
        out[k] = v[:, :n] if k not in ("pose_std", "map_size") else v
    return out


def act_batch(net: AssociationNet, obs: dict, deterministic: bool = True, generator=None) -> np.ndarray:
    """(B, M) action codes for a stacked numpy observation."""
    M = obs["meas_mask"].shape[1]
    n = max(1, int(obs["meas_mask"].sum(1).max()))
    with torch.no_grad():
        logits, _ = net(obs_to_torch(trim(obs, n)))
        if deterministic:
            codes = logits.argmax(-1)
        else:
            probs = torch.softmax(logits, -1).reshape(-1, logits.shape[-1])
            codes = torch.multinomial(probs, 1, generator=generator).reshape(logits.shape[:2])
    out = np.full((obs["meas"].shape[0], M), net.cfg.n_candidates + 1, dtype=np.int64)  # CLUTTER in empty slots
    out[:, :n] = codes.numpy()
    return out


def evaluate_net(net: AssociationNet, env_id: str, env_kwargs, seeds) -> dict:
    """Greedy play on held-out seeds; mean of the episode metrics (missed_assoc_pct, assoc_tpr, ...).

    ``env_kwargs``: one mapping for every episode, or a callable from the episode's number j (0, 1, ...) to its
    mapping (:meth:`TrainingConfig.env_kwargs_for`)."""
    kwargs_for = env_kwargs if callable(env_kwargs) else (lambda j: env_kwargs)
    rows = []
    was_training = net.training
    net.eval()
    for j, s in enumerate(seeds):
        env = make_env(env_id, kwargs_for(j), expose_truth=True, echo=net.cfg.echo)
        obs, _ = env.reset(seed=int(s))
        done = False
        ret = 0.0
        while not done:
            a = act_batch(net, stack_obs([obs]))[0]
            obs, r, term, trunc, info = env.step(a)
            ret += r
            done = term or trunc
        m = info["episode_metrics"]
        rows.append({"missed_assoc_pct": m["missed_assoc_pct"], "assoc_tpr": m["assoc_tpr"],
                     "assoc_tnr": m["assoc_tnr"], "return": ret, "n_deferred": m.get("n_deferred", 0)})
        env.close()
    net.train(was_training)
    return {f"eval_{k}": float(np.mean([r[k] for r in rows])) for k in rows[0]}


class CsvLog:
    """Appends rows (dicts) to a CSV file; the header is the first row's keys plus any later new keys' order."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fields: list[str] | None = None
        self.rows: list[dict] = []
        self.t0 = time.perf_counter()

    def write(self, row: dict) -> None:
        row = {"wall_s": round(time.perf_counter() - self.t0, 2), **row}
        self.rows.append(row)
        fields = list(dict.fromkeys(k for r in self.rows for k in r))
        with open(self.path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=fields)
            w.writeheader()
            w.writerows(self.rows)
