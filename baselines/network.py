"""A permutation-aware association policy network (pure torch).

Per pending measurement i the options are its K gated candidate landmarks and NEW, CLUTTER, DEFER. Each option is a
token: a candidate's token is built from its innovation *whitened by its covariance S* (the Cholesky factor of S),
d2, log det S, the correlation of S, the confirmed flag and the rival counts (:mod:`baselines.features`); the three
other options are learned embeddings. All of an option token is offset by the measurement's own token (range, bearing,
age, its best d2, the pose uncertainty and map size).

A block is: attention among the K + 3 options of each measurement (masked by ``action_mask``) -> pooled into the
measurement token -> self-attention among the pending measurements (masked by ``meas_mask``, with one always-present
global token) -> broadcast back to the options. No position enters anywhere: the scores are equivariant over
measurement slots and over candidate slots, so the decision does not depend on the order of measurements or
landmarks. Each (measurement, option) pair gets one logit; masked options get ``-1e9`` (never chosen). A value head
(sum and mean pooling) serves PPO.

Checkpoints are plain ``torch.save`` dicts ``{"config": {...}, "state_dict": ...}``: loading needs torch only.
"""

from __future__ import annotations

import math
import pickle
from dataclasses import asdict, dataclass

import torch
from torch import nn

from .features import ECHO_KEY, RIVAL_KEY

__all__ = ["NetConfig", "AssociationNet", "save_checkpoint", "load_checkpoint", "MASKED_LOGIT", "obs_to_torch"]

MASKED_LOGIT = -1e9
_EPS = 1e-9


@dataclass(frozen=True)
class NetConfig:
    """Shape and size of :class:`AssociationNet`.

    Attributes
    ----------
    max_measurements, n_candidates : M and K of the env's observation
    d_model : width of every token
    n_heads : attention heads
    n_blocks : option-attention + measurement-attention blocks
    gate : chi-square gate of d2 (features are scaled by it)
    range_scale : [m] scale of the range feature (the sensor's max range)
    max_deferral : [frames] scale of the age feature
    echo : the measurement tokens also read the two-frame echo features (``meas_echo``,
        :func:`baselines.features.echo_features`), which the two-frame expert's labels need
    """

    max_measurements: int = 64
    n_candidates: int = 4
    d_model: int = 64
    n_heads: int = 4
    n_blocks: int = 2
    gate: float = 9.21
    range_scale: float = 20.0
    max_deferral: int = 2
    echo: bool = False

    def __post_init__(self):
        if not isinstance(self.echo, bool):
            raise ValueError(f"NetConfig.echo: must be True or False, got {self.echo!r}")
        for name in ("max_measurements", "n_candidates", "d_model", "n_heads", "n_blocks", "max_deferral"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= (0 if name == "max_deferral" else 1)):
                raise ValueError(f"NetConfig.{name}: must be a positive integer, got {v!r}")
        if self.d_model % self.n_heads:
            raise ValueError(f"NetConfig.d_model: must be divisible by n_heads={self.n_heads}, got {self.d_model}")
        for name in ("gate", "range_scale"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"NetConfig.{name}: must be a finite number > 0, got {v!r}")

    @classmethod
    def for_env(cls, env, **kw) -> "NetConfig":
        """The config matching an env's scenario (M, K, gate, range, deferral)."""
        sc = env.unwrapped.scenario
        return cls(max_measurements=sc.max_measurements, n_candidates=sc.n_candidates, gate=float(sc.gate),
                   range_scale=float(sc.max_range), max_deferral=int(sc.max_deferral), **kw)


N_CAND_FEATURES = 10
N_MEAS_FEATURES = 8
N_GLOBAL_FEATURES = 6
N_ECHO_FEATURES = 2


def _mlp(n_in: int, d: int, n_out: int | None = None) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, d), nn.ReLU(), nn.Linear(d, n_out or d))


def obs_to_torch(obs: dict, device="cpu") -> dict:
    """A (batched or single) numpy observation dict as float tensors with a batch axis."""
    out = {}
    for k, v in obs.items():
        t = torch.as_tensor(v, device=device).float()
        out[k] = t
    if out["meas"].dim() == 2:
        out = {k: v.unsqueeze(0) for k, v in out.items()}
    return out


def candidate_features(obs: dict, cfg: NetConfig) -> torch.Tensor:
    """(B, M, K, N_CAND_FEATURES): whitened innovation, d2, log det S, correlation, confirmed, rivals, d2 gap."""
    nu = obs["cand_innov"]
    S = obs["cand_S"]
    cmask = obs["cand_mask"]
    s11 = S[..., 0].clamp_min(_EPS)
    l11 = s11.sqrt()
    l21 = S[..., 1] / l11
    l22 = (S[..., 2] - l21 * l21).clamp_min(_EPS).sqrt()
    e1 = nu[..., 0] / l11  # L^-1 nu: whitened innovation, e^T e = d2
    e2 = (nu[..., 1] - l21 * e1) / l22
    d2 = obs["cand_d2"] / cfg.gate
    logdet = (torch.log(l11) + torch.log(l22)) / 5.0
    corr = S[..., 1] / (S[..., 0].clamp_min(_EPS) * S[..., 2].clamp_min(_EPS)).sqrt()
    big = torch.where(cmask > 0, d2, torch.full_like(d2, 10.0))
    gap = d2 - big.min(dim=-1, keepdim=True).values  # d2 above the row's best candidate (order-free)
    rival = obs.get(RIVAL_KEY)
    if rival is None:
        rival = torch.zeros(*d2.shape, 2, device=d2.device)
    f = torch.stack([e1.clamp(-5, 5), e2.clamp(-5, 5), d2, d2.sqrt(), logdet.clamp(-5, 5), corr.clamp(-1, 1),
                     obs["cand_confirmed"], gap.clamp(0, 2)], dim=-1)
    f = torch.cat([f, rival], dim=-1)
    return f * cmask.unsqueeze(-1)


def measurement_features(obs: dict, cfg: NetConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, M, N_MEAS_FEATURES) per measurement and (B, N_GLOBAL_FEATURES) global features."""
    meas = obs["meas"]
    cmask = obs["cand_mask"]
    d2 = obs["cand_d2"] / cfg.gate
    n_cand = cmask.sum(-1)
    best = torch.where(cmask > 0, d2, torch.full_like(d2, 1.5)).min(-1).values
    age = meas[..., 2]
    f = torch.stack([meas[..., 0] / cfg.range_scale, torch.cos(meas[..., 1]), torch.sin(meas[..., 1]),
                     age / max(cfg.max_deferral, 1), (age == 0).float(), n_cand / cfg.n_candidates, best,
                     obs["action_mask"][..., -1]], dim=-1)
    if cfg.echo:
        f = torch.cat([f, obs[ECHO_KEY]], dim=-1)
    f = f * obs["meas_mask"].unsqueeze(-1)
    n_meas = obs["meas_mask"].sum(-1, keepdim=True)
    g = torch.cat([torch.log(obs["pose_std"].clamp_min(1e-6)) / 5.0, torch.log1p(obs["map_size"]) / 5.0,
                   n_meas / cfg.max_measurements], dim=-1)
    return f, g


class _Attention(nn.Module):
    """Multi-head self-attention with a key padding mask (True = padded); plain einsum, cheap for short sets."""

    def __init__(self, d: int, h: int):
        super().__init__()
        self.h = h
        self.qkv = nn.Linear(d, 3 * d)
        self.out = nn.Linear(d, d)

    def forward(self, x, pad):
        N, T, d = x.shape
        q, k, v = self.qkv(x).reshape(N, T, 3, self.h, d // self.h).unbind(2)
        s = torch.einsum("nthc,nshc->nhts", q, k) / math.sqrt(d // self.h)
        s = s.masked_fill(pad[:, None, None, :], MASKED_LOGIT)
        a = torch.einsum("nhts,nshc->nthc", torch.softmax(s, -1), v).reshape(N, T, d)
        return self.out(a)


class _Block(nn.Module):
    def __init__(self, d: int, h: int):
        super().__init__()
        self.opt_attn = _Attention(d, h)
        self.opt_ln1, self.opt_ln2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.opt_ff = _mlp(d, 2 * d, d)
        self.pool = nn.Linear(d, d)
        self.meas_attn = _Attention(d, h)
        self.meas_ln1, self.meas_ln2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.meas_ff = _mlp(d, 2 * d, d)
        self.back = nn.Linear(d, d)

    def forward(self, opt, meas, glob, opt_pad, meas_pad):
        # opt (B, M, O, d), meas (B, M, d), glob (B, 1, d); *_pad True where padded
        B, M, O, d = opt.shape
        x = opt.reshape(B * M, O, d)
        pad = opt_pad.reshape(B * M, O)
        a = self.opt_attn(x, pad)
        x = self.opt_ln1(x + a)
        x = self.opt_ln2(x + self.opt_ff(x))
        opt = x.reshape(B, M, O, d)
        w = (~opt_pad).unsqueeze(-1).float()
        pooled = (opt * w).sum(2) / w.sum(2).clamp_min(1.0)
        meas = meas + self.pool(pooled)
        y = torch.cat([glob, meas], dim=1)  # the global token is always there: no all-masked attention row
        ypad = torch.cat([torch.zeros_like(meas_pad[:, :1]), meas_pad], dim=1)
        a = self.meas_attn(y, ypad)
        y = self.meas_ln1(y + a)
        y = self.meas_ln2(y + self.meas_ff(y))
        glob, meas = y[:, :1], y[:, 1:]
        opt = opt + self.back(meas).unsqueeze(2)
        return opt, meas, glob


class AssociationNet(nn.Module):
    """Scores every (measurement, option) pair of a slam-gym observation.

    ``forward(obs) -> (logits (B, M, K + 3), value (B,))``; ``obs`` holds tensors with a batch axis, as the env's
    observation (plus ``cand_rival`` when present). Option order: the K candidates, NEW, CLUTTER, DEFER.
    """

    def __init__(self, cfg: NetConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.cand_in = _mlp(N_CAND_FEATURES, d)
        self.meas_in = _mlp(N_MEAS_FEATURES + N_ECHO_FEATURES * cfg.echo + N_GLOBAL_FEATURES, d)
        self.glob_in = _mlp(N_GLOBAL_FEATURES, d)
        self.special = nn.Parameter(torch.randn(3, d) * 0.1)  # NEW, CLUTTER, DEFER
        self.meas_to_opt = nn.Linear(d, d)
        self.blocks = nn.ModuleList(_Block(d, cfg.n_heads) for _ in range(cfg.n_blocks))
        self.score = _mlp(2 * d, d, 1)
        self.value = _mlp(3 * d, d, 1)

    def encode(self, obs: dict):
        """Tokens after the blocks: options (B, M, O, d), measurements (B, M, d), global (B, 1, d)."""
        cfg = self.cfg
        K = cfg.n_candidates
        cf = candidate_features(obs, cfg)
        mf, g = measurement_features(obs, cfg)
        B, M = mf.shape[:2]
        meas = self.meas_in(torch.cat([mf, g.unsqueeze(1).expand(B, M, -1)], -1))
        glob = self.glob_in(g).unsqueeze(1)
        cand = self.cand_in(cf)
        opt = torch.cat([cand, self.special.expand(B, M, 3, -1)], dim=2) + self.meas_to_opt(meas).unsqueeze(2)
        opt_pad = obs["action_mask"][..., : K + 3] <= 0
        meas_pad = obs["meas_mask"] <= 0
        for blk in self.blocks:
            opt, meas, glob = blk(opt, meas, glob, opt_pad, meas_pad)
        return opt, meas, glob, opt_pad, meas_pad

    def forward(self, obs: dict, detach_value: bool = False):
        """``(logits (B, M, K + 3), value (B,))``; ``detach_value``: the value head's gradient stops at its own
        layers (PPO warm-started from imitation: an untrained critic must not reshape the policy's tokens)."""
        opt, meas, glob, opt_pad, meas_pad = self.encode(obs)
        O = opt.shape[2]
        logits = self.score(torch.cat([opt, meas.unsqueeze(2).expand(-1, -1, O, -1)], -1)).squeeze(-1)
        logits = logits.masked_fill(opt_pad, MASKED_LOGIT)
        if detach_value:
            meas, glob = meas.detach(), glob.detach()
        w = (~meas_pad).unsqueeze(-1).float()
        s = (meas * w).sum(1)
        v = self.value(torch.cat([glob.squeeze(1), s / 10.0, s / w.sum(1).clamp_min(1.0)], -1)).squeeze(-1)
        return logits, v

    def act(self, obs: dict, deterministic: bool = True) -> torch.Tensor:
        """(B, M) action codes: the best allowed option (or a sample)."""
        with torch.no_grad():
            logits, _ = self.forward(obs)
        if deterministic:
            return logits.argmax(-1)
        return torch.distributions.Categorical(logits=logits).sample()


def save_checkpoint(path, net: AssociationNet, **meta) -> None:
    """A plain torch checkpoint: config, state dict and free-form metadata (training command, scores)."""
    torch.save({"config": asdict(net.cfg), "state_dict": net.state_dict(), "meta": meta}, path)


def load_checkpoint(path, map_location="cpu") -> tuple[AssociationNet, dict]:
    """The network of a checkpoint (eval mode) and its metadata; needs torch only (no SB3).

    Raises
    ------
    ValueError
        ``"<path>: not a slam-gym checkpoint (<reason>)"`` for a file that is damaged, not a torch file, or a torch
        file not written by :func:`save_checkpoint` (missing entries, a config or weights that do not fit the net).
        A missing or unreadable file raises the usual ``OSError``.
    """

    def refuse(reason: str) -> ValueError:
        return ValueError(f"{path}: not a slam-gym checkpoint ({reason})")

    try:
        ck = torch.load(path, map_location=map_location, weights_only=True)
    except (FileNotFoundError, IsADirectoryError, PermissionError):
        raise
    except EOFError as exc:
        raise refuse("the file is empty or cut short") from exc
    except (pickle.UnpicklingError, RuntimeError, OSError, ValueError) as exc:
        text = str(exc)
        # torch's weights-only message is a paragraph; its reason (e.g. "Unsupported operand 103") follows this
        head, sep, tail = text.partition("WeightsUnpickler error:")
        if sep:
            text = tail.split("Check the documentation")[0]
        raise refuse(f"torch.load failed: {type(exc).__name__}: {_short(text)}") from exc
    if not isinstance(ck, dict):
        raise refuse(f"it holds a {type(ck).__name__}, not a dict")
    missing = [k for k in ("config", "state_dict") if k not in ck]
    if missing:
        raise refuse(f"no {' or '.join(repr(k) for k in missing)} entry; it has {sorted(map(str, ck))}")
    if not isinstance(ck["config"], dict):
        raise refuse(f"its 'config' is a {type(ck['config']).__name__}, not a dict")
    try:
        net = AssociationNet(NetConfig(**ck["config"]))
    except (TypeError, ValueError) as exc:
        raise refuse(f"bad config: {_short(str(exc))}") from exc
    try:
        net.load_state_dict(ck["state_dict"])
    except (RuntimeError, TypeError, AttributeError) as exc:
        raise refuse(f"its weights do not fit its config: {_short(str(exc))}") from exc
    net.eval()
    meta = ck.get("meta", {})
    return net, meta if isinstance(meta, dict) else {}


def _short(text: str, limit: int = 200) -> str:
    """``text`` on one line, at most ``limit`` characters."""
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."
