"""Imitation of the truth decisions: behaviour cloning on the env's ``truth_action``, then DAgger.

Each iteration plays ``n_envs`` envs for ``rollout_steps`` steps. In every step of every env, with probability
``beta`` the *expert* (the oracle's codes, ``info["truth_action"]``) acts, else the *learner* (the network's greedy
choice); either way the visited observation is stored with the expert's codes as its label. ``beta`` falls
linearly from ``beta_start`` to ``beta_end`` over the first ``beta_decay_frac`` of training, so later data comes from
the states the learner itself reaches (its own mistakes: a wrong association shifts the pose, a missed landmark is
mapped twice) and it learns what the expert does there (Ross, Gordon and Bagnell, "A reduction of imitation learning
and structured prediction to no-regret online learning", AISTATS 2011). The aggregated data set is a ring buffer;
after each iteration ``grad_steps`` minibatch steps of masked cross-entropy are taken on it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch
from torch import nn

from .common import (EVAL_SEED_BASE, TRAIN_SEED_LIMIT, CsvLog, TrainingConfig, act_batch, evaluate_net, make_env,
                     positive_int, positive_number, stack_obs, trim, unit_interval)
from .deferral import deferral_codes
from .network import AssociationNet, NetConfig, load_checkpoint, obs_to_torch, save_checkpoint

__all__ = ["ImitationConfig", "train_imitation", "expert_codes", "BIRTH_RULES"]


@dataclass(frozen=True)
class ImitationConfig(TrainingConfig):
    """Hyperparameters of :func:`train_imitation` (the YAML keys of ``baselines/hyperparams/imitation.yml``): those
    of :class:`baselines.common.TrainingConfig` (n_envs: envs played in lockstep, one batched forward per step;
    batch_size: observations per minibatch; eval_every, eval_episodes, net, env_kwargs) and these.

    Attributes
    ----------
    total_steps : env steps in all (over all envs)
    rollout_steps : steps per env per iteration
    grad_steps : minibatch updates per iteration
    lr : Adam learning rate
    buffer_size : observations kept (ring buffer)
    beta_start, beta_end, beta_decay_frac : expert-action probability schedule (DAgger)
    assoc_weight : loss weight of the slots whose label is a candidate landmark (the ones missed_assoc_pct counts)
    new_weight : loss weight of the slots labelled NEW (with the two-frame expert at clutter 0.1, about 1 in 60 of
        the decided first returns is a new landmark: at weight 1 a learner calls them all CLUTTER and never maps)
    birth_rule : "ungated_new" (default): the expert starts a landmark (NEW) from every measurement without a gated
        candidate, false returns included, as NN and JCBB do; "truth": the oracle's codes unchanged (CLUTTER for
        such false returns). One frame cannot tell a new landmark's first return from clutter, so a learner of the
        "truth" labels learns CLUTTER there and never builds a map (seen in a first run: assoc_tpr 0).
        "defer": the two-frame expert of :mod:`baselines.deferral` (DEFER where one frame is ambiguous and the
        next frame settles it).
    """

    algo: ClassVar[str] = "imitation"
    total_steps: int = 20000
    rollout_steps: int = 100
    grad_steps: int = 50
    lr: float = 1e-3
    buffer_size: int = 20000
    beta_start: float = 1.0
    beta_end: float = 0.0
    beta_decay_frac: float = 0.5
    assoc_weight: float = 2.0
    new_weight: float = 1.0
    birth_rule: str = "ungated_new"

    def __post_init__(self):
        super().__post_init__()
        self.require(("total_steps", "rollout_steps", "grad_steps", "buffer_size"), positive_int, "an integer >= 1")
        self.require(("beta_start", "beta_end", "beta_decay_frac"), unit_interval, "in [0, 1]")
        self.require(("birth_rule",), lambda v: v in BIRTH_RULES, f"one of {BIRTH_RULES}")
        self.require(("lr", "assoc_weight", "new_weight"), positive_number, "a number > 0")


BIRTH_RULES = ("ungated_new", "truth", "defer")


def expert_codes(obs: dict, truth_action: np.ndarray, birth_rule: str = "ungated_new") -> np.ndarray:
    """The expert's codes for an observation (batched or not): the oracle's, with the birth rule applied.

    Parameters
    ----------
    obs : observation dict with ``cand_mask`` (..., M, K) and ``meas_mask`` (..., M)
    truth_action : (..., M) the env's ``info["truth_action"]``
    """
    codes = np.array(truth_action, dtype=np.int64, copy=True)
    if birth_rule == "ungated_new":  # ("defer": the two-frame expert's codes have their own birth rule)
        K = obs["cand_mask"].shape[-1]
        ungated = (obs["cand_mask"].sum(-1) == 0) & (obs["meas_mask"] > 0)
        codes[ungated & (codes == K + 1)] = K
    return codes


class _Buffer:
    """Ring buffer of observations (dict of arrays) and their label codes."""

    def __init__(self, capacity: int):
        self.capacity = capacity
        self.data: dict[str, np.ndarray] | None = None
        self.n = 0
        self.pos = 0

    def add(self, obs: dict, labels: np.ndarray) -> None:
        B = labels.shape[0]
        if self.data is None:
            self.data = {k: np.zeros((self.capacity, *v.shape[1:]), v.dtype) for k, v in obs.items()}
            self.data["label"] = np.zeros((self.capacity, labels.shape[1]), np.int64)
        idx = (self.pos + np.arange(B)) % self.capacity
        for k, v in obs.items():
            self.data[k][idx] = v
        self.data["label"][idx] = labels
        self.pos = int((self.pos + B) % self.capacity)
        self.n = min(self.n + B, self.capacity)

    def sample(self, rng: np.random.Generator, size: int) -> dict:
        idx = rng.integers(0, self.n, size=size)
        return {k: v[idx] for k, v in self.data.items()}


def imitation_loss(net: AssociationNet, batch: dict, assoc_weight: float,
                   new_weight: float = 1.0) -> tuple[torch.Tensor, dict]:
    """Masked cross-entropy of the labels over the used slots; returns the loss and accuracy statistics."""
    K = net.cfg.n_candidates
    n = max(1, int(batch["meas_mask"].sum(1).max()))
    labels = torch.as_tensor(batch["label"][:, :n])
    obs = obs_to_torch(trim({k: v for k, v in batch.items() if k != "label"}, n))
    logits, _ = net(obs)
    used = obs["meas_mask"] > 0
    # a label the mask forbids (cannot happen with the oracle's codes; guarded anyway) is not trained on
    allowed = torch.gather(obs["action_mask"], -1, labels.unsqueeze(-1)).squeeze(-1) > 0
    used = used & allowed
    ce = nn.functional.cross_entropy(logits.reshape(-1, logits.shape[-1]), labels.reshape(-1), reduction="none")
    ce = ce.reshape(labels.shape)
    w = torch.where(labels < K, assoc_weight, torch.where(labels == K, new_weight, 1.0)) * used
    loss = (ce * w).sum() / w.sum().clamp_min(1.0)
    with torch.no_grad():
        pred = logits.argmax(-1)
        ok = (pred == labels) & used
        a = (labels < K) & used
        stats = {"loss": float(loss), "acc": float(ok.sum() / used.sum().clamp_min(1)),
                 "acc_assoc": float((ok & a).sum() / a.sum().clamp_min(1))}
    return loss, stats


def train_imitation(env_id: str, cfg: ImitationConfig, out: Path, seed: int = 0, init: str | None = None,
                    progress: bool = True, meta: dict | None = None) -> AssociationNet:
    """Train by behaviour cloning + DAgger; write ``out`` (checkpoint, overwritten as it goes) and ``out``.csv.

    Training episodes use seeds ``(seed * 100003 + k) % TRAIN_SEED_LIMIT`` (k = 0, 1, ...); the logged evaluations
    use EVAL_SEED_BASE + j (validation seeds, logged only: the checkpoint written is the last one).
    """
    from tqdm import tqdm

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    log = CsvLog(out.with_suffix(".csv"))
    if init:
        net, _ = load_checkpoint(init)
        net.train()
        echo = net.cfg.echo
    else:
        echo = bool(cfg.net.get("echo", False))
    envs = [make_env(env_id, cfg.env_kwargs_for(j), expose_truth=True, echo=echo) for j in range(cfg.n_envs)]
    if not init:
        net = AssociationNet(NetConfig.for_env(envs[0], **cfg.net))
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    buf = _Buffer(cfg.buffer_size)
    episode = 0

    def next_seed():
        nonlocal episode
        s = (seed * 100003 + episode) % TRAIN_SEED_LIMIT
        episode += 1
        return s

    def label(env, info) -> np.ndarray:
        return deferral_codes(env) if cfg.birth_rule == "defer" else info["truth_action"]

    obs, labels = [], []
    for e in envs:
        o, info = e.reset(seed=next_seed())
        obs.append(o)
        labels.append(label(e, info))
    steps = 0
    next_eval = cfg.eval_every or cfg.total_steps
    decay = max(1.0, cfg.beta_decay_frac * cfg.total_steps)
    bar = tqdm(total=cfg.total_steps, desc=f"imitation {env_id}", unit="step", disable=not progress)
    meta = dict(meta or {})
    it = 0
    while steps < cfg.total_steps:
        beta = cfg.beta_start + (cfg.beta_end - cfg.beta_start) * min(1.0, steps / decay)
        rew, n_rew = 0.0, 0
        net.eval()
        for _ in range(cfg.rollout_steps):
            o = stack_obs(obs)
            lab = expert_codes(o, np.stack(labels), cfg.birth_rule)
            buf.add(o, lab)
            learner = act_batch(net, o) if beta < 1.0 else lab
            expert = rng.random(len(envs)) < beta
            act = np.where(expert[:, None], lab, learner)
            for j, e in enumerate(envs):
                o2, r, term, trunc, info = e.step(act[j])
                rew += r
                n_rew += 1
                if term or trunc:
                    o2, info = e.reset(seed=next_seed())
                obs[j], labels[j] = o2, label(e, info)
            steps += len(envs)
            bar.update(len(envs))
        net.train()
        stats = []
        for _ in range(cfg.grad_steps):
            loss, st = imitation_loss(net, buf.sample(rng, cfg.batch_size), cfg.assoc_weight, cfg.new_weight)
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(net.parameters(), 1.0)
            opt.step()
            stats.append(st)
        it += 1
        row = {"iteration": it, "env_steps": steps, "episodes": episode, "beta": round(beta, 4),
               "reward_per_step": rew / max(n_rew, 1), "buffer": buf.n,
               **{k: float(np.mean([s[k] for s in stats])) for k in stats[0]}}
        if steps >= next_eval or steps >= cfg.total_steps:
            row.update(evaluate_net(net, env_id, cfg.env_kwargs_for, range(EVAL_SEED_BASE, EVAL_SEED_BASE + cfg.eval_episodes)))
            next_eval += cfg.eval_every or cfg.total_steps
            save_checkpoint(out, net, algo="imitation", env_id=env_id, env_steps=steps, **meta)
        log.write(row)
        bar.set_postfix(loss=f"{row['loss']:.3f}", acc=f"{row['acc_assoc']:.3f}", beta=f"{beta:.2f}")
    bar.close()
    for e in envs:
        e.close()
    net.eval()
    save_checkpoint(out, net, algo="imitation", env_id=env_id, env_steps=steps, **meta)
    return net
