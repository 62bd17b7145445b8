"""The greedy forward pass of :class:`baselines.network.AssociationNet` in numpy, for playing on CPU.

One observation of n measurement slots is a few dozen tiny matrix products; torch's per-call overhead dominates
those, so the agents run this mirror of the torch forward instead (same weights, same maths, checked against the
torch network to 1e-4 in tests/baselines/test_fast.py). Logits only: the value head is not needed to play.
"""

from __future__ import annotations

import math

import numpy as np

from .features import RIVAL_KEY
from .network import MASKED_LOGIT, NetConfig

__all__ = ["NumpyPolicy"]

_EPS = 1e-9


def _ln(x, w, b, eps=1e-5):
    mu = x.mean(-1, keepdims=True)
    var = ((x - mu) ** 2).mean(-1, keepdims=True)
    return (x - mu) / np.sqrt(var + eps) * w + b


class NumpyPolicy:
    """Logits of one observation from an AssociationNet state dict (numpy float32 arrays)."""

    def __init__(self, cfg: NetConfig, state_dict: dict):
        self.cfg = cfg
        self.p = {k: v.detach().cpu().numpy().astype(np.float32) if hasattr(v, "detach") else np.asarray(v, np.float32)
                  for k, v in state_dict.items()}
        # weights pre-transposed (contiguous), the score layer split into its option and measurement halves
        self.wt = {k[: -len(".weight")]: np.ascontiguousarray(v.T) for k, v in self.p.items() if k.endswith(".weight")}
        d = cfg.d_model
        w = self.wt.pop("score.0")
        self.score_opt, self.score_meas = np.ascontiguousarray(w[:d]), np.ascontiguousarray(w[d:])
        self.scale = np.float32(1.0 / math.sqrt(d // cfg.n_heads))

    # ---- layers ------------------------------------------------------------------------------------------------
    def _lin(self, name, x):
        return x @ self.wt[name] + self.p[f"{name}.bias"]

    def _mlp(self, name, x):
        return self._lin(f"{name}.2", np.maximum(self._lin(f"{name}.0", x), 0.0))

    def _attn(self, name, x, pad):
        N, T, d = x.shape
        h = self.cfg.n_heads
        qkv = self._lin(f"{name}.qkv", x).reshape(N, T, 3, h, d // h).transpose(2, 0, 3, 1, 4)  # (3, N, h, T, c)
        q, k, v = qkv[0], qkv[1], qkv[2]
        s = (q @ k.transpose(0, 1, 3, 2)) * self.scale
        s = np.where(pad[:, None, None, :], np.float32(MASKED_LOGIT), s)
        s = np.exp(s - s.max(-1, keepdims=True))
        s /= s.sum(-1, keepdims=True)
        a = (s @ v).transpose(0, 2, 1, 3).reshape(N, T, d)
        return self._lin(f"{name}.out", a)

    def _ln(self, name, x):
        return _ln(x, self.p[f"{name}.weight"], self.p[f"{name}.bias"])

    # ---- features (as baselines.network.candidate_features / measurement_features, one observation) -------------
    def _features(self, obs):
        cfg = self.cfg
        S = obs["cand_S"].astype(np.float32)
        nu = obs["cand_innov"]
        cmask = obs["cand_mask"].astype(np.float32)
        l11 = np.sqrt(np.maximum(S[..., 0], _EPS))
        l21 = S[..., 1] / l11
        l22 = np.sqrt(np.maximum(S[..., 2] - l21 * l21, _EPS))
        e1 = nu[..., 0] / l11
        e2 = (nu[..., 1] - l21 * e1) / l22
        d2 = obs["cand_d2"] / np.float32(cfg.gate)
        logdet = (np.log(l11) + np.log(l22)) / 5.0
        corr = S[..., 1] / np.sqrt(np.maximum(S[..., 0], _EPS) * np.maximum(S[..., 2], _EPS))
        gap = d2 - np.where(cmask > 0, d2, 10.0).min(-1, keepdims=True)
        rival = obs.get(RIVAL_KEY)
        if rival is None:
            rival = np.zeros((*d2.shape, 2), np.float32)
        cf = np.concatenate([np.stack([np.clip(e1, -5, 5), np.clip(e2, -5, 5), d2, np.sqrt(d2),
                                       np.clip(logdet, -5, 5), np.clip(corr, -1, 1),
                                       obs["cand_confirmed"].astype(np.float32), np.clip(gap, 0, 2)], -1),
                             rival], -1) * cmask[..., None]
        meas = obs["meas"]
        mm = obs["meas_mask"].astype(np.float32)
        age = meas[:, 2]
        best = np.where(cmask > 0, d2, 1.5).min(-1)
        mf = np.stack([meas[:, 0] / cfg.range_scale, np.cos(meas[:, 1]), np.sin(meas[:, 1]),
                       age / max(cfg.max_deferral, 1), (age == 0).astype(np.float32), cmask.sum(-1) / cfg.n_candidates,
                       best, obs["action_mask"][:, -1].astype(np.float32)], -1) * mm[:, None]
        g = np.concatenate([np.log(np.maximum(obs["pose_std"], 1e-6)) / 5.0, np.log1p(obs["map_size"]) / 5.0,
                            [mm.sum() / cfg.max_measurements]]).astype(np.float32)
        return cf.astype(np.float32), mf.astype(np.float32), g

    def logits(self, obs: dict) -> np.ndarray:
        """(n, K + 3) logits of an observation dict of n slots (no batch axis); masked options at MASKED_LOGIT."""
        K = self.cfg.n_candidates
        cf, mf, g = self._features(obs)
        n = mf.shape[0]
        meas = self._mlp("meas_in", np.concatenate([mf, np.broadcast_to(g, (n, g.shape[0]))], -1))
        glob = self._mlp("glob_in", g)[None]
        cand = self._mlp("cand_in", cf)
        special = np.broadcast_to(self.p["special"], (n, 3, self.p["special"].shape[1]))
        opt = np.concatenate([cand, special], 1) + self._lin("meas_to_opt", meas)[:, None]
        opt_pad = obs["action_mask"][:, : K + 3] <= 0
        meas_pad = obs["meas_mask"] <= 0
        for b in range(self.cfg.n_blocks):
            pre = f"blocks.{b}"
            x = opt
            x = self._ln(f"{pre}.opt_ln1", x + self._attn(f"{pre}.opt_attn", x, opt_pad))
            x = self._ln(f"{pre}.opt_ln2", x + self._mlp(f"{pre}.opt_ff", x))
            opt = x
            w = (~opt_pad)[..., None].astype(np.float32)
            pooled = (opt * w).sum(1) / np.maximum(w.sum(1), 1.0)
            meas = meas + self._lin(f"{pre}.pool", pooled)
            y = np.concatenate([glob, meas], 0)[None]
            ypad = np.concatenate([[False], meas_pad])[None]
            y = self._ln(f"{pre}.meas_ln1", y + self._attn(f"{pre}.meas_attn", y, ypad))
            y = self._ln(f"{pre}.meas_ln2", y + self._mlp(f"{pre}.meas_ff", y))
            glob, meas = y[0, :1], y[0, 1:]
            opt = opt + self._lin(f"{pre}.back", meas)[:, None]
        # score.0 on [option token | measurement token], split: W [o; m] = W_o o + W_m m (m once per measurement)
        hidden = np.maximum(opt @ self.score_opt + (meas @ self.score_meas + self.p["score.0.bias"])[:, None], 0.0)
        logits = self._lin("score.2", hidden)[..., 0]
        return np.where(opt_pad, MASKED_LOGIT, logits)
