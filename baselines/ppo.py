"""MaskablePPO (sb3-contrib) with the association network as features extractor and policy head.

:class:`AssociationExtractor` is an SB3 ``BaseFeaturesExtractor`` for the env's Dict observation: its features are
the network's per-slot option logits, flattened (M (K + 3)), followed by its value estimate. The policy
(:class:`MaskableAssociationPolicy`) passes the logits straight to the MultiDiscrete masked distribution (the action
net is the identity, so the scores stay shared over slots and permutation-equivariant) and the value through a
1 x 1 linear layer. After training, the network is saved as a plain torch checkpoint
(:func:`baselines.network.save_checkpoint`), which the learned agents load without SB3.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from .common import (EVAL_SEED_BASE, CsvLog, TrainingConfig, evaluate_net, make_env, positive_int, positive_number,
                     unit_interval)
from .features import RivalFeatureWrapper
from .network import MASKED_LOGIT, AssociationNet, NetConfig, load_checkpoint, save_checkpoint

from sb3_contrib import MaskablePPO  # noqa: E402
from sb3_contrib.common.maskable.distributions import MaskableDistribution  # noqa: E402
from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402
from stable_baselines3.common.monitor import Monitor  # noqa: E402
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize  # noqa: E402

__all__ = ["AssociationExtractor", "MaskableAssociationPolicy", "BatchedMaskableDistribution", "PPOConfig",
           "build_ppo", "train_ppo", "make_vec_env", "VEC_ENVS", "DISTRIBUTIONS"]

#: the masked logit of sb3-contrib's MaskableCategorical (a masked option's logit is replaced by this)
_HUGE_NEG = -1e8


class BatchedMaskableDistribution(MaskableDistribution):
    """The masked MultiDiscrete distribution of M slots with O options each, as one (B, M, O) tensor.

    It is the product of M independent categoricals, as sb3-contrib's ``MaskableMultiCategoricalDistribution``, but
    computed in a handful of batched operations instead of M ``Categorical`` objects (64 slots: 64 objects, each
    normalising, masking and gathering on its own, which dominated the PPO update). With ``z`` the logits where the
    mask allows and ``-1e8`` where it does not (the same replacement as ``MaskableCategorical``):

        log p(a_m) = z_{m, a_m} - logsumexp_o z_{m, o},     log p(a) = sum_m log p(a_m)
        H = - sum_m sum_{o allowed} p_{m, o} log p_{m, o}

    (masked options contribute nothing to H, as in ``MaskableCategorical.entropy``). Sampling draws each slot with
    ``torch.multinomial`` over the rows' probabilities; the mode is the argmax of each slot.
    """

    def __init__(self, action_dims):
        super().__init__()
        dims = [int(d) for d in action_dims]
        if len(set(dims)) != 1:
            raise ValueError(f"BatchedMaskableDistribution: action_dims must all be equal, got {sorted(set(dims))}")
        self.action_dims = dims
        self.n_slots, self.n_options = len(dims), dims[0]
        self._logits: torch.Tensor | None = None  # as given, (B, M, O)
        self._masks: torch.Tensor | None = None
        self._log_p: torch.Tensor | None = None  # normalised, masked

    def proba_distribution_net(self, latent_dim: int) -> nn.Module:
        return nn.Linear(latent_dim, self.n_slots * self.n_options)

    def proba_distribution(self, action_logits: torch.Tensor) -> "BatchedMaskableDistribution":
        self._logits = action_logits.reshape(-1, self.n_slots, self.n_options)
        self._masks = None
        self._normalise()
        return self

    def _normalise(self) -> None:
        z = self._logits
        if self._masks is not None:
            z = torch.where(self._masks, z, torch.tensor(_HUGE_NEG, dtype=z.dtype, device=z.device))
        self._log_p = z - torch.logsumexp(z, dim=-1, keepdim=True)

    def apply_masking(self, masks) -> None:
        if self._logits is None:
            raise RuntimeError("BatchedMaskableDistribution: set the logits (proba_distribution) before the masks")
        if masks is None:
            self._masks = None
        else:
            self._masks = torch.as_tensor(masks, dtype=torch.bool, device=self._logits.device).reshape(
                self._logits.shape)
        self._normalise()

    def log_prob(self, actions: torch.Tensor) -> torch.Tensor:
        a = actions.reshape(-1, self.n_slots, 1).long()
        return torch.gather(self._log_p, -1, a).squeeze(-1).sum(-1)

    def entropy(self) -> torch.Tensor:
        p_log_p = self._log_p.exp() * self._log_p
        if self._masks is not None:
            p_log_p = torch.where(self._masks, p_log_p, torch.zeros((), dtype=p_log_p.dtype))
        return -p_log_p.sum((-1, -2))

    def sample(self) -> torch.Tensor:
        p = self._log_p.exp().reshape(-1, self.n_options)
        return torch.multinomial(p, 1).reshape(-1, self.n_slots)

    def mode(self) -> torch.Tensor:
        return self._log_p.argmax(-1)

    def actions_from_params(self, action_logits: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        self.proba_distribution(action_logits)
        return self.get_actions(deterministic=deterministic)

    def log_prob_from_params(self, action_logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        actions = self.actions_from_params(action_logits)
        return actions, self.log_prob(actions)


class AssociationExtractor(BaseFeaturesExtractor):
    """SB3 features extractor: ``[logits (M (K + 3)) | value (1)]`` of an :class:`AssociationNet`.

    Keyword arguments are the :class:`NetConfig` fields other than M and K (read from the observation space), and
    ``detach_value`` (default True): the critic's gradient trains only the value head.
    """

    def __init__(self, observation_space: spaces.Dict, detach_value: bool = True, **net_kwargs):
        M, K = observation_space["cand_mask"].shape
        super().__init__(observation_space, features_dim=M * (K + 3) + 1)
        self.net = AssociationNet(NetConfig(max_measurements=M, n_candidates=K, **net_kwargs))
        self.detach_value = bool(detach_value)

    def forward(self, observations: dict) -> torch.Tensor:
        K = self.net.cfg.n_candidates
        B, M = observations["meas_mask"].shape
        n = max(1, int(observations["meas_mask"].sum(1).max()))
        short = {k: (v if k in ("pose_std", "map_size") else v[:, :n]) for k, v in observations.items()}
        logits, value = self.net(short, detach_value=self.detach_value)
        if n < M:  # empty slots: CLUTTER only
            pad = torch.full((B, M - n, K + 3), MASKED_LOGIT, dtype=logits.dtype)
            pad[..., K + 1] = 0.0
            logits = torch.cat([logits, pad], dim=1)
        return torch.cat([logits.reshape(B, -1), value.unsqueeze(-1)], dim=1)


class _SplitLatent(nn.Module):
    """The 'mlp extractor': logits to the actor, the value to the critic."""

    def __init__(self, features_dim: int):
        super().__init__()
        self.latent_dim_pi = features_dim - 1
        self.latent_dim_vf = 1

    def forward(self, features):
        return features[:, :-1], features[:, -1:]

    def forward_actor(self, features):
        return features[:, :-1]

    def forward_critic(self, features):
        return features[:, -1:]


#: "batched": :class:`BatchedMaskableDistribution` (the default); "per_slot": sb3-contrib's
#: MaskableMultiCategoricalDistribution (the same distribution, one Categorical per slot; kept for the benchmark)
DISTRIBUTIONS = ("batched", "per_slot")


class MaskableAssociationPolicy(MaskableActorCriticPolicy):
    """MaskablePPO policy whose logits are the association network's scores (no extra action layer), with the
    masked MultiDiscrete distribution batched over slots (:class:`BatchedMaskableDistribution`)."""

    def __init__(self, observation_space, action_space, lr_schedule, distribution: str = "batched", **kwargs):
        if distribution not in DISTRIBUTIONS:
            raise ValueError(f"MaskableAssociationPolicy: distribution must be one of {DISTRIBUTIONS}, "
                             f"got {distribution!r}")
        self.distribution = distribution
        kwargs.setdefault("features_extractor_class", AssociationExtractor)
        kwargs["ortho_init"] = False  # keep the network's own (or the imitation) weights
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)

    def _get_constructor_parameters(self) -> dict:
        return {**super()._get_constructor_parameters(), "distribution": self.distribution}

    def _build_mlp_extractor(self) -> None:
        self.mlp_extractor = _SplitLatent(self.features_dim)

    def _build(self, lr_schedule) -> None:
        if self.distribution == "batched":
            self.action_dist = BatchedMaskableDistribution(self.action_space.nvec.tolist())
        super()._build(lr_schedule)
        self.action_net = nn.Identity()
        self.value_net = nn.Linear(1, 1)
        with torch.no_grad():
            self.value_net.weight.fill_(1.0)
            self.value_net.bias.zero_()
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    @property
    def association_net(self) -> AssociationNet:
        return self.features_extractor.net


VEC_ENVS = ("subproc", "dummy")


@dataclass(frozen=True)
class PPOConfig(TrainingConfig):
    """Hyperparameters of :func:`train_ppo` (the YAML keys of ``baselines/hyperparams/ppo.yml``): those of
    :class:`baselines.common.TrainingConfig` (n_envs, batch_size, eval_every, eval_episodes, net, env_kwargs) and
    these.

    Attributes
    ----------
    total_timesteps : env steps in all
    n_steps, n_epochs, learning_rate, gamma, gae_lambda, clip_range, ent_coef, vf_coef, max_grad_norm, target_kl :
        MaskablePPO's arguments
    vec_env : "subproc" (default): each env in its own process (SB3's ``SubprocVecEnv``), so that the envs step
        while the policy's process waits; "dummy": all in the training process (``DummyVecEnv``)
    """

    algo: ClassVar[str] = "ppo"
    total_timesteps: int = 10000
    # each update: n_steps per env of rollout, then n_epochs passes over it in minibatches
    n_steps: int = 64
    batch_size: int = 64
    n_epochs: int = 4
    # the objective and its optimiser
    learning_rate: float = 1e-4
    gamma: float = 0.9
    gae_lambda: float = 0.9
    # the trust region: the ratio's clip, and an early stop of the epochs on the approximate KL (None: no stop)
    clip_range: float = 0.1
    target_kl: float | None = None
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    vec_env: str = "subproc"

    def __post_init__(self):
        super().__post_init__()
        self.require(("total_timesteps", "n_steps", "n_epochs"), positive_int, "an integer >= 1")
        self.require(("learning_rate", "clip_range"), positive_number, "a number > 0")
        self.require(("gamma", "gae_lambda"), unit_interval, "in [0, 1]")
        self.require(("vec_env",), lambda v: v in VEC_ENVS, f"one of {VEC_ENVS}")


class _EnvFactory:
    """A picklable env constructor (SubprocVecEnv sends it to the worker): the env id, monitored, rival feature."""

    def __init__(self, env_id: str, env_kwargs: dict, echo: bool = False):
        self.env_id, self.env_kwargs, self.echo = env_id, dict(env_kwargs), bool(echo)

    def __call__(self) -> gym.Env:
        import slam_gym  # noqa: F401  (registers the ids in the worker)

        return RivalFeatureWrapper(Monitor(gym.make(self.env_id, **self.env_kwargs)), echo=self.echo)


def make_vec_env(env_id: str, n_envs: int, env_kwargs=None, seed: int = 0,
                 gamma: float = 0.9, vec_env: str = "subproc", echo: bool = False) -> VecNormalize:
    """n_envs monitored envs with the rival feature, rewards normalised (VecNormalize).

    ``env_kwargs``: one mapping for every env, or a callable from the env's number j to its mapping
    (:meth:`baselines.common.TrainingConfig.env_kwargs_for`).

    ``vec_env="subproc"``: one process per env (SB3's ``SubprocVecEnv``, started by forkserver where the platform
    has it), so that on a machine with several cores the envs step in parallel and beside the policy's process;
    ``"dummy"``: all in this process.
    """
    if vec_env not in VEC_ENVS:
        raise ValueError(f"make_vec_env: vec_env must be one of {VEC_ENVS}, got {vec_env!r}")
    kwargs_for = env_kwargs if callable(env_kwargs) else (lambda j: env_kwargs or {})
    factories = [_EnvFactory(env_id, kwargs_for(j), echo) for j in range(n_envs)]
    venv = SubprocVecEnv(factories) if vec_env == "subproc" else DummyVecEnv(factories)
    venv.seed(seed)
    # rewards are sums over a frame's measurements (tens per step): scale them for the critic
    return VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=gamma)


class _Progress(BaseCallback):
    """tqdm bar, CSV log per rollout, held-out evaluation and checkpoint every ``eval_every`` steps."""

    def __init__(self, env_id, cfg: PPOConfig, out: Path, log: CsvLog, meta: dict, progress: bool):
        super().__init__()
        self.env_id, self.cfg, self.out, self.log, self.meta, self.progress = env_id, cfg, out, log, meta, progress
        self.next_eval = cfg.eval_every or cfg.total_timesteps
        self.rollouts = 0
        self._rew: list[float] = []

    def _on_training_start(self):
        from tqdm import tqdm

        self.bar = tqdm(total=self.cfg.total_timesteps, desc=f"ppo {self.env_id}", unit="step",
                        disable=not self.progress)

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        self._rew.append(float(np.mean(self.training_env.get_original_reward())))
        return True

    def _on_rollout_end(self):
        self.rollouts += 1
        row = {"rollout": self.rollouts, "env_steps": self.num_timesteps,
               "reward_per_step": float(np.mean(self._rew)) if self._rew else float("nan"),
               **{k.replace("train/", ""): v for k, v in self.logger.name_to_value.items() if k.startswith("train/")}}
        if self.num_timesteps >= self.next_eval:
            net = self.model.policy.association_net
            row.update(evaluate_net(net, self.env_id, self.cfg.env_kwargs_for,
                                    range(EVAL_SEED_BASE, EVAL_SEED_BASE + self.cfg.eval_episodes)))
            save_checkpoint(self.out, net, algo="ppo", env_id=self.env_id, env_steps=self.num_timesteps, **self.meta)
            self.next_eval += self.cfg.eval_every or self.cfg.total_timesteps
        self._rew.clear()
        self.log.write(row)
        self.bar.set_postfix(r=f"{row['reward_per_step']:.2f}")

    def _on_training_end(self):
        self.bar.close()


def build_ppo(env_id: str, cfg: PPOConfig, seed: int = 0, init: str | None = None,
              distribution: str = "batched") -> MaskablePPO:
    """The MaskablePPO model of :func:`train_ppo` on its vectorised envs (``model.get_env()``), not yet trained:
    the network warm-started from ``init`` when given."""
    net_kwargs = dict(cfg.net)
    init_net = None
    if init:
        init_net, _ = load_checkpoint(init)
        c = dataclasses.asdict(init_net.cfg)
        net_kwargs = {k: c[k] for k in ("d_model", "n_heads", "n_blocks", "gate", "range_scale", "max_deferral",
                                        "echo")}
    else:
        probe = make_env(env_id, cfg.env_kwargs_for(0))
        sc = probe.unwrapped.scenario
        probe.close()
        net_kwargs = {"gate": float(sc.gate), "range_scale": float(sc.max_range), "max_deferral": int(sc.max_deferral),
                      **net_kwargs}
    venv = make_vec_env(env_id, cfg.n_envs, cfg.env_kwargs_for, seed, cfg.gamma, cfg.vec_env,
                        echo=bool(net_kwargs.get("echo", False)))
    model = MaskablePPO(
        MaskableAssociationPolicy, venv, n_steps=cfg.n_steps, batch_size=cfg.batch_size, n_epochs=cfg.n_epochs,
        learning_rate=cfg.learning_rate, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda, clip_range=cfg.clip_range,
        ent_coef=cfg.ent_coef, vf_coef=cfg.vf_coef, max_grad_norm=cfg.max_grad_norm, target_kl=cfg.target_kl,
        policy_kwargs={"features_extractor_kwargs": net_kwargs, "distribution": distribution}, seed=seed,
        device="cpu", verbose=0,
    )
    if init_net is not None:
        model.policy.association_net.load_state_dict(init_net.state_dict())
    return model


def train_ppo(env_id: str, cfg: PPOConfig, out: Path, seed: int = 0, init: str | None = None,
              progress: bool = True, meta: dict | None = None) -> AssociationNet:
    """Train MaskablePPO; write ``out`` (plain torch checkpoint of the network) and ``out``.csv (the log)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    model = build_ppo(env_id, cfg, seed, init)
    log = CsvLog(out.with_suffix(".csv"))
    meta = dict(meta or {}, init=init)
    model.learn(cfg.total_timesteps, callback=_Progress(env_id, cfg, out, log, meta, progress))
    net = model.policy.association_net
    net.eval()
    save_checkpoint(out, net, algo="ppo", env_id=env_id, env_steps=int(model.num_timesteps), **meta)
    model.get_env().close()
    return net
