"""The greedy forward pass of :class:`baselines.network.AssociationNet` in numpy, for playing on CPU.

One observation is a few dozen small matrix products; torch's per-call overhead dominates those, so the agents run
this mirror of the torch forward instead (same weights, the same function up to float rounding, checked against the
torch network in tests/baselines/test_fast.py). Logits only: the value head is not needed to play.

On one observation numpy's cost is per operation and per row of the innermost loop, not per flop, so the forward is
rearranged, exactly in algebra, into fewer and smaller operations with long inner loops:

- **Only the candidate slots in use.** A masked option token influences nothing but its own logit, which is
  replaced by ``MASKED_LOGIT``: it is no key of the option attention and is left out of the pool. The encoder puts a
  measurement's gated candidates first, so only the first ``kmax`` candidate slots (the most any measurement of the
  observation uses) are kept, with NEW, CLUTTER and DEFER: at clutter 0.03 that is 3-5 option slots, not K + 3 = 7.
- **Slot-major option tokens** ``(option slot, measurement, feature)``: the option attention's softmax and the pool
  reduce over the leading axis, which numpy does with long contiguous inner loops.
- **Folded linear maps.** The residual stream is never formed: every LayerNorm reads only the centred residual, and
  centring (``I - 11^T/d``) is linear, so it is folded into the products that build the residual (the candidate MLP's
  second layer, the measurement-to-option offset and block 0's QKV projection are one product; the attention output
  projection, the FF's second layer). A LayerNorm's affine is folded into the products that read its output; the
  attention scale sits in the query weights; constant biases are merged; the last block's measurement attention
  forms queries only for the measurement tokens (the global token's output is not read); the back projection and
  the score layer's measurement half are one product.
"""

from __future__ import annotations

import math

import numpy as np

from .features import RIVAL_KEY
from .network import MASKED_LOGIT, N_CAND_FEATURES, N_GLOBAL_FEATURES, N_MEAS_FEATURES, NetConfig

__all__ = ["NumpyPolicy"]

_EPS = 1e-9
_LN_EPS = 1e-5
_F32 = np.float32
_MASKED = _F32(MASKED_LOGIT)


class NumpyPolicy:
    """Logits of one observation from an AssociationNet state dict.

    Parameters
    ----------
    cfg : the network's :class:`~baselines.network.NetConfig`
    state_dict : the network's state dict (torch tensors or arrays)
    """

    def __init__(self, cfg: NetConfig, state_dict: dict):
        self.cfg = cfg
        p = {k: (v.detach().cpu().numpy() if hasattr(v, "detach") else np.asarray(v)).astype(np.float64)
             for k, v in state_dict.items()}
        d, h = cfg.d_model, cfg.n_heads
        self.d, self.h, self.c = d, h, d // h
        nb = cfg.n_blocks
        rd = math.sqrt(d)
        # centring, scaled by 1/sqrt(d) so that the squared norm of a centred row is its variance; LayerNorm then
        # gives z / sqrt(d), and every weight that reads a normalised row carries the sqrt(d) back (ln weight * rd)
        C = (np.eye(d) - 1.0 / d) / rd

        def W(name):  # (in, out): x @ W(name) + b(name) is the torch layer
            return p[f"{name}.weight"].T

        def b(name):
            return p[f"{name}.bias"]

        def qkv(name):  # the attention scale folded into the query columns
            w, bb = W(name).copy(), b(name).copy()
            w[:, :d] *= 1.0 / math.sqrt(d // h)
            bb[:d] *= 1.0 / math.sqrt(d // h)
            return w, bb

        pre = [f"blocks.{i}" for i in range(nb)]
        # block entry, options: a token x -> [C (x + b_out) | q k v of x] = x A4 + c4
        A4, c4 = [], []
        Am, cm = [], []  # the same for the measurement tokens: y -> [q k v | C (y + b_out)]
        for pr in pre:
            wq, bq = qkv(f"{pr}.opt_attn.qkv")
            A4.append(np.concatenate([C, wq], 1))
            c4.append(np.concatenate([b(f"{pr}.opt_attn.out") @ C, bq]))
            wq, bq = qkv(f"{pr}.meas_attn.qkv")
            Am.append(np.concatenate([wq, C], 1))
            cm.append(np.concatenate([bq, b(f"{pr}.meas_attn.out") @ C]))

        f = {}
        # ---- embedding and block 0's entry ----------------------------------------------------------------------
        f["c1"] = np.concatenate([W("cand_in.0"), b("cand_in.0")[None]], 0)  # the features carry a ones column
        wm1 = W("meas_in.0")
        f["m1"] = wm1[:N_MEAS_FEATURES]
        # the global features enter the measurement MLP as a per-call bias; with glob_in's first layer: one product
        f["g1"] = np.concatenate([np.concatenate([wm1[N_MEAS_FEATURES:], W("glob_in.0")], 1),
                                  np.concatenate([b("meas_in.0"), b("glob_in.0")])[None]], 0)
        f["g2"], f["g2b"] = W("glob_in.2"), b("glob_in.2")
        wc2, bc2 = W("cand_in.2"), b("cand_in.2")
        wm2, bm2 = W("meas_in.2"), b("meas_in.2")
        wmo, bmo = W("meas_to_opt"), b("meas_to_opt")
        # option token = (candidate MLP output or special embedding) + measurement offset, offset = meas Wmo + bmo
        f["cand4"] = wc2 @ A4[0]
        f["sp4"] = p["special"] @ A4[0] - bc2 @ A4[0]  # bc2 A4 comes back with the row term
        row_b = (bm2 @ wmo + bmo) @ A4[0] + c4[0] + bc2 @ A4[0]
        # one product: [measurement token (+ the pool's constant when block 0 is the last) | its option row term]
        blocks = [self._block(p, pr, C, rd, W, b) for pr in pre]
        f["m2"] = np.concatenate([wm2, wm2 @ wmo @ A4[0]], 1)
        f["m2b"] = np.concatenate([bm2 + blocks[0]["poolb"], row_b])
        for i, blk in enumerate(blocks):
            blk["Am"], blk["cm"] = Am[i], cm[i]
            if i + 1 < nb:  # the next block's entry from this block's normalised option tokens and measurement tokens
                w2, b2 = blk["oln2w"], blk["oln2b"]
                blk["next_z"] = w2[:, None] * A4[i + 1]
                blk["next_m"] = blk["back"] @ A4[i + 1]
                blk["next_mb"] = (blk["backb"] + b2) @ A4[i + 1] + c4[i + 1]
        # ---- score layer on [option token | measurement token] of the last block ------------------------------
        last = blocks[-1]
        ws = W("score.0")
        wso, wsm, bs = ws[:d], ws[d:], b("score.0")
        g = last["back"] @ wso + wsm  # the measurement token's weight: through the back projection and directly
        f["s_opt"] = last["oln2w"][:, None] * wso
        f["s_row"] = last["mln2w"][:, None] * g
        f["s_rowb"] = last["mln2b"] @ g + (last["oln2b"] + last["backb"]) @ wso + bs
        f["s2"] = W("score.2")[:, 0]
        self.score_bias = float(b("score.2")[0])
        self.hsum = np.kron(np.eye(h), np.ones((self.c, 1))).astype(_F32)  # (d, h): sums each head's columns
        self.hexp = np.ascontiguousarray(self.hsum.T)
        cast = lambda t: {k: np.ascontiguousarray(v, dtype=_F32) for k, v in t.items()}  # noqa: E731
        self.f = cast(f)
        self.blocks = [cast(blk) for blk in blocks]
        self._tiled: dict = {}

    @staticmethod
    def _block(p, pr, C, rd, W, b):
        """One block's folded weights (float64)."""
        blk = {}
        blk["oo"] = W(f"{pr}.opt_attn.out") @ C
        blk["mo"] = W(f"{pr}.meas_attn.out") @ C
        for side in ("opt", "meas"):
            s = side[0]
            w1, b1 = p[f"{pr}.{side}_ln1.weight"] * rd, p[f"{pr}.{side}_ln1.bias"]
            f1, fb1 = W(f"{pr}.{side}_ff.0"), b(f"{pr}.{side}_ff.0")
            f2, fb2 = W(f"{pr}.{side}_ff.2"), b(f"{pr}.{side}_ff.2")
            # z1 -> [FF hidden pre-activation | C (x1 + ff bias 2)], x1 = z1 w1 + b1 (LN1's output, the residual)
            blk[f"{s}f1"] = np.concatenate([w1[:, None] * f1, w1[:, None] * C], 1)
            blk[f"{s}f1b"] = np.concatenate([b1 @ f1 + fb1, (b1 + fb2) @ C])
            blk[f"{s}f2"] = f2 @ C
            blk[f"{s}ln2w"], blk[f"{s}ln2b"] = p[f"{pr}.{side}_ln2.weight"] * rd, p[f"{pr}.{side}_ln2.bias"]
        blk["back"], blk["backb"] = W(f"{pr}.back"), b(f"{pr}.back")
        # the pool reads normalised tokens: pooled(z w + b) Wp + bp = pooled(z) (w Wp) + (b Wp + bp)
        wp = W(f"{pr}.pool")
        blk["poolz"] = blk["oln2w"][:, None] * wp
        blk["poolb"] = blk["oln2b"] @ wp + b(f"{pr}.pool")
        return blk

    # ---- pieces ------------------------------------------------------------------------------------------------
    def _tile(self, key, vec, rows):
        """``vec`` repeated over ``rows`` rows (cached): adding a same-shape array is faster than broadcasting."""
        t = self._tiled.get(key)
        if t is None or t.shape[0] < rows:
            t = self._tiled[key] = np.tile(vec, (max(rows, self.cfg.max_measurements * (self.cfg.n_candidates + 3)), 1))
        return t[:rows]

    @staticmethod
    def _norm(xc):
        """LayerNorm (no affine) of rows already centred and scaled by 1/sqrt(d): xc / sqrt(var + eps), in place."""
        var = np.einsum("ij,ij->i", xc, xc)
        var += _F32(_LN_EPS)
        np.sqrt(var, out=var)
        xc /= var[:, None]
        return xc

    def _ff(self, z, blk, s, tiled=False):
        """The FF half of a block side on normalised rows z: the centred LN2 input C (x1 + FF(x1))."""
        y = z @ blk[f"{s}f1"]
        y += self._tile((id(blk), s), blk[f"{s}f1b"], y.shape[0]) if tiled else blk[f"{s}f1b"]
        d2 = 2 * self.d
        hid = y[:, :d2]
        np.maximum(hid, 0, out=hid)
        r = hid @ blk[f"{s}f2"]
        r += y[:, d2:]
        return r

    # ---- features (as baselines.network.candidate_features / measurement_features) ------------------------------
    def features(self, obs: dict):
        """Features of an observation dict of n slots (padded slots allowed).

        Returns
        -------
        cf : (kmax, n, N_CAND_FEATURES + 1) candidate features, slot-major, with a ones column
        mf : (n, N_MEAS_FEATURES) measurement features
        g : (N_GLOBAL_FEATURES + 1,) global features with a ones entry
        kmax : the last candidate slot any measurement uses, + 1
        """
        cfg = self.cfg
        cmask = obs["cand_mask"]
        used = np.flatnonzero(cmask.any(0))
        kmax = int(used[-1]) + 1 if used.size else 0
        cm = cmask > 0
        d2 = obs["cand_d2"] * _F32(1.0 / cfg.gate)
        meas = obs["meas"]
        mm = obs["meas_mask"] > 0
        n = meas.shape[0]
        mf = np.empty((n, N_MEAS_FEATURES), _F32)
        mf[:, 0] = meas[:, 0] * _F32(1.0 / cfg.range_scale)
        np.cos(meas[:, 1], out=mf[:, 1])
        np.sin(meas[:, 1], out=mf[:, 2])
        age = meas[:, 2]
        mf[:, 3] = age * _F32(1.0 / max(cfg.max_deferral, 1))
        mf[:, 4] = age == 0
        mf[:, 5] = cm.sum(-1) * _F32(1.0 / cfg.n_candidates)
        np.minimum.reduce(np.where(cm, d2, _F32(1.5)), -1, out=mf[:, 6])
        mf[:, 7] = obs["action_mask"][:, -1]
        if not mm.all():
            mf *= mm[:, None]
        g = np.empty(N_GLOBAL_FEATURES + 1, _F32)
        np.log(np.maximum(obs["pose_std"], _F32(1e-6)), out=g[:3])
        np.log1p(obs["map_size"], out=g[3:5])
        g[:5] *= _F32(0.2)
        g[5] = mm.sum() / cfg.max_measurements
        g[6] = 1.0
        cf = np.empty((kmax, n, N_CAND_FEATURES + 1), _F32)
        if kmax:
            cfT = cf.transpose(1, 0, 2)  # (n, kmax, features) view
            S = obs["cand_S"][:, :kmax].astype(_F32)
            nu = obs["cand_innov"][:, :kmax]
            d2k = d2[:, :kmax]
            s11 = np.maximum(S[..., 0], _F32(_EPS))
            l11 = np.sqrt(s11)
            l21 = S[..., 1] / l11
            l22 = np.sqrt(np.maximum(S[..., 2] - l21 * l21, _F32(_EPS)))
            e1 = nu[..., 0] / l11  # L^-1 nu: whitened innovation, e^T e = d2
            e2 = (nu[..., 1] - l21 * e1) / l22
            np.minimum(np.maximum(e1, _F32(-5)), _F32(5), out=cfT[..., 0])
            np.minimum(np.maximum(e2, _F32(-5)), _F32(5), out=cfT[..., 1])
            cfT[..., 2] = d2k
            np.sqrt(d2k, out=cfT[..., 3])
            logdet = (np.log(l11) + np.log(l22)) * _F32(0.2)
            np.minimum(np.maximum(logdet, _F32(-5)), _F32(5), out=cfT[..., 4])
            corr = S[..., 1] / np.sqrt(s11 * np.maximum(S[..., 2], _F32(_EPS)))
            np.minimum(np.maximum(corr, _F32(-1)), _F32(1), out=cfT[..., 5])
            cfT[..., 6] = obs["cand_confirmed"][:, :kmax]
            gap = d2k - np.minimum.reduce(np.where(cm, d2, _F32(10.0)), -1, keepdims=True)
            np.minimum(np.maximum(gap, _F32(0)), _F32(2), out=cfT[..., 7])
            rival = obs.get(RIVAL_KEY)
            if rival is not None:
                cfT[..., 8:10] = rival[:, :kmax]
            else:
                cfT[..., 8:10] = 0.0
            cfT[..., :10] *= cm[:, :kmax, None]
            cfT[..., 10] = 1.0
        return cf, mf, g, kmax

    # ---- forward -----------------------------------------------------------------------------------------------
    def forward(self, cf, mf, g, kmax, action_mask, meas_mask=None, bias=None):
        """Logits from :meth:`features`: a (K + 3, n) array (slot-major; ``.T`` is the usual (n, K + 3)) with masked
        options at MASKED_LOGIT, ``bias`` ((K + 3,) or None) added to the others.

        ``action_mask`` (n, K + 3); ``meas_mask`` (n,) marks the real measurement slots (None: all n are real)."""
        f, d, h = self.f, self.d, self.h
        K = self.cfg.n_candidates
        n = mf.shape[0]
        O = kmax + 3
        T = O * n
        amT = action_mask.T
        allowed = np.concatenate([amT[:kmax], amT[K: K + 3]], 0) > 0  # (O, n), the kept slots
        key_bias = np.where(allowed, _F32(0.0), _MASKED)  # (O, n)
        kb = np.repeat(key_bias, h, axis=1)[:, None, :]  # (O, 1, n h): the scores' layout (key, query, n h)
        wpool = allowed.astype(_F32)
        wpool /= wpool.sum(0)  # CLUTTER is always allowed: no empty row
        wpool = wpool[:, :, None]
        meas_bias = None
        if meas_mask is not None and not np.all(meas_mask > 0):
            meas_bias = np.concatenate([[_F32(0.0)], np.where(meas_mask > 0, _F32(0.0), _MASKED)])

        # embedding: the measurement MLP (global features as a per-call bias) and the global MLP
        gh = g @ f["g1"]  # [measurement MLP bias | global MLP hidden]
        hm = mf @ f["m1"]
        hm += gh[:d]
        np.maximum(hm, 0, out=hm)
        mrow = hm @ f["m2"]
        mrow += f["m2b"]
        meas = mrow[:, :d]  # (+ block 0's pool constant)
        glob = np.maximum(gh[None, d:], 0) @ f["g2"]
        glob += f["g2b"]
        X = np.empty((O, n, 4 * d), _F32)  # block 0's entry: [centred residual | q k v], slot-major
        if kmax:
            hc = cf.reshape(kmax * n, -1) @ f["c1"]
            np.maximum(hc, 0, out=hc)
            np.matmul(hc, f["cand4"], out=X[:kmax].reshape(kmax * n, 4 * d))
        X[kmax:] = f["sp4"][:, None]
        X += mrow[None, :, d:]

        nb = len(self.blocks)
        nh = n * h
        for bi, blk in enumerate(self.blocks):
            last = bi == nb - 1
            # ---- attention among each measurement's options: scores (key slot, query slot, n h) ----------------
            q = X[..., d: 2 * d]
            prod = X[..., 2 * d: 3 * d][:, None] * q[None]  # (O, O, n, d)
            s = (prod.reshape(-1, d) @ self.hsum).reshape(O, O, nh)
            s += kb
            s -= np.maximum.reduce(s, 0)
            np.exp(s, out=s)
            s /= np.add.reduce(s, 0)
            e = (s.reshape(-1, h) @ self.hexp).reshape(O, O, n, d)
            e *= X[..., 3 * d:][:, None]
            a = np.add.reduce(e, 0).reshape(T, d)
            xc = a @ blk["oo"]
            xc += X[..., :d].reshape(T, d)
            z = self._norm(self._ff(self._norm(xc), blk, "o", tiled=True))  # normalised option tokens (T, d)
            # ---- pool into the measurement tokens ----------------------------------------------------------------
            pz = z.reshape(O, n, d) * wpool
            pooled = np.add.reduce(pz, 0)
            if bi:  # (block 0's pool constant is in the embedding's bias)
                meas = meas + blk["poolb"]
            meas = meas + pooled @ blk["poolz"]
            # ---- attention among the measurements and the global token ------------------------------------------
            y = np.concatenate([glob, meas], 0)
            Y = y @ blk["Am"]
            Y += blk["cm"]
            nq0 = 1 if last else 0  # the last block reads only the measurement tokens' outputs
            qm = Y[nq0:, :d].reshape(-1, h, self.c).transpose(1, 0, 2)  # (h, nq, c)
            km = Y[:, d: 2 * d].reshape(-1, h, self.c).transpose(1, 2, 0)  # (h, c, n + 1)
            sm = qm @ km
            if meas_bias is not None:
                sm += meas_bias
            sm -= sm.max(-1, keepdims=True)
            np.exp(sm, out=sm)
            sm /= sm.sum(-1, keepdims=True)
            am = (sm @ Y[:, 2 * d: 3 * d].reshape(-1, h, self.c).transpose(1, 0, 2)).transpose(1, 0, 2)
            xm = am.reshape(-1, d) @ blk["mo"]
            xm += Y[nq0:, 3 * d:]
            zm = self._norm(self._ff(self._norm(xm), blk, "m"))
            if last:
                row = zm @ f["s_row"]
                row += f["s_rowb"]
                hid = (z @ f["s_opt"]).reshape(O, n, d)
                hid += row
                np.maximum(hid, 0, out=hid)
                logit = hid.reshape(T, d) @ f["s2"]
            else:
                y = zm * blk["mln2w"]
                y += blk["mln2b"]
                glob, meas = y[:1], y[1:]
                X = (z @ blk["next_z"]).reshape(O, n, 4 * d)
                nxt = meas @ blk["next_m"]
                nxt += blk["next_mb"]
                X += nxt
        logit = logit.reshape(O, n)
        sb = np.full(K + 3, _F32(self.score_bias))
        if bias is not None:
            sb += bias
        out = np.full((K + 3, n), _MASKED)
        np.add(logit[:kmax], sb[:kmax, None], out=out[:kmax])
        np.add(logit[kmax:], sb[K:, None], out=out[K:])
        out[:kmax][~allowed[:kmax]] = _MASKED
        out[K:][~allowed[kmax:]] = _MASKED
        return out

    def logits(self, obs: dict, bias=None) -> np.ndarray:
        """(n, K + 3) logits of an observation dict of n slots (no batch axis); masked options at MASKED_LOGIT."""
        cf, mf, g, kmax = self.features(obs)
        return self.forward(cf, mf, g, kmax, obs["action_mask"], obs["meas_mask"], bias).T
