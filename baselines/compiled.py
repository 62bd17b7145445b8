"""The learned agents' forward compiled by numba (``kernels="numba"``; the default ``"auto"`` takes it where numba
imports, :mod:`baselines.policy`): :class:`CompiledPolicy`, the interface of :class:`baselines.fast.NumpyPolicy`,
which stays the reference.

Nothing is derived twice: :class:`CompiledPolicy` takes the reference's folded weights (``NumpyPolicy.f`` and
``NumpyPolicy.blocks``, whose construction states the algebra) and :func:`forward_tokens` evaluates the products,
attentions and normalisations that :meth:`NumpyPolicy.forward` evaluates, in one compiled call: the products go to
BLAS (``np.dot``), the rest are loops. :func:`problem_features` builds the inputs that
:meth:`NumpyPolicy.problem_inputs` builds, one gated pair at a time, and :func:`decide` is the agent's decision rule
(:meth:`baselines.agent.LearnedAgent.decide_reference`). On one observation the numpy path's cost is its ~140
operations' overheads; here a decision is two compiled calls. What differs from the reference:

- **Only the allowed option tokens.** A token that is not allowed is no key of its measurement's option attention,
  has weight 0 in the pool and a masked logit, so it changes nothing: the reference computes it to keep its arrays
  rectangular, the kernel does not (at clutter 0.03 about 3.3 tokens per measurement against ``kmax + 3`` = 4).
- **The block-diagonal embedding.** The reference's two embedding products carry the global MLP in every row; the
  kernel forms the global token once (from the first row, all rows hold the same global features) and the
  measurement rows from the measurement half of the weights (the other blocks are zero, checked at construction).
- **Softmax sums** are summed directly (the reference's ones column of the measurement values is not read), with the
  max shift always applied; masked keys are left out rather than given -1e9.

Float32 throughout, as the reference; sums run in their own order (BLAS's, and the loops may reassociate and fuse
multiply-adds: numba's fastmath without nnan / ninf), so the logits agree with the reference's to float32 rounding
(about 1e-6 relative), not bit for bit; the decisions are the same except where two options are within that rounding
of each other (tests/baselines/test_compiled.py).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from slam_gym.kernels.pairs import clip

from . import features as _features
from .fast import CF_HI, CF_LO
from .features import CLAMP
from .network import MASKED_LOGIT, N_CAND_FEATURES, N_GLOBAL_FEATURES, N_MEAS_FEATURES

__all__ = ["CompiledPolicy", "problem_features", "forward_tokens", "problem_logits", "echo_features"]

_F32 = np.float32
#: the forward's loops may reassociate sums (vectorised reductions) and fuse multiply-adds: float32 rounding in
#: another order, as BLAS has; NaN and inf keep their meaning (no nnan / ninf)
_FAST = {"reassoc", "contract", "nsz", "arcp"}
#: the reference's folded weights the kernel reads, in the order of the packed layout
GLOBAL_KEYS = ("c1", "cand4", "sp4", "emb1m", "emb1g", "emb2m", "emb2mb", "emb2g", "emb2gb", "s_opt", "s_row",
               "s_rowb", "s2")
BLOCK_KEYS = ("oo", "of1res", "of1b", "of2", "poolz", "poolb", "Am", "cm", "mo", "mf1res", "mf1b", "mf2", "mln2w",
              "mln2b", "next_z", "next_m", "next_mb")
_NG, _NB = len(GLOBAL_KEYS), len(BLOCK_KEYS)


def echo_features(problem, max_measurements: int) -> np.ndarray:
    """:func:`baselines.features.echo_features` with its pairs in one compiled loop (:func:`_echo_pairs`) instead of
    (n, n, 2, 2) arrays: the same points and the same expressions in the same order, without fastmath, so the same
    values for finite inputs and gate (tested; with a NaN point numpy's minimum spreads the NaN, the loop skips it)."""
    return _features.echo_features(problem, max_measurements, pairs=_echo_pairs)


@njit(cache=True, error_model="numpy")
def _echo_pairs(m, C, frames, gate, clamp, out):
    """out[i] = (min(#{j: frame j != frame i, d2_ij <= gate}, clamp) / clamp, min(min_j d2_ij / gate, 2)), with
    d2_ij = (S11 d0^2 - 2 S01 d0 d1 + S00 d1^2) / det S for S = C_i + C_j, d = m_i - m_j, pairs with det S <= 0 left
    out (as the reference's infinite d2)."""
    n = frames.shape[0]
    for i in range(n):
        count = 0
        best = np.inf
        for j in range(n):
            if frames[j] == frames[i]:
                continue
            s00 = C[i, 0, 0] + C[j, 0, 0]
            s01 = C[i, 0, 1] + C[j, 0, 1]
            s10 = C[i, 1, 0] + C[j, 1, 0]
            s11 = C[i, 1, 1] + C[j, 1, 1]
            det = s00 * s11 - s01 * s10
            if not det > 0:
                continue
            d0 = m[i, 0] - m[j, 0]
            d1 = m[i, 1] - m[j, 1]
            d2 = (s11 * (d0 * d0) - 2 * s01 * d0 * d1 + s00 * (d1 * d1)) / det
            if d2 <= gate:
                count += 1
            if d2 < best:
                best = d2
        out[i, 0] = min(count, clamp) / clamp
        out[i, 1] = min(best / gate, 2.0)


class CompiledPolicy:
    """:class:`baselines.fast.NumpyPolicy`'s forward and problem inputs through numba kernels.

    Parameters
    ----------
    reference : the :class:`~baselines.fast.NumpyPolicy` whose folded weights are evaluated
    """

    kernels = "numba"

    def __init__(self, reference):
        self.reference = reference
        self.cfg = cfg = reference.cfg
        d = reference.d
        f = reference.f
        emb1, emb2 = f["emb1"], f["emb2"]
        nm = reference.n_row  # the measurement rows' own features (and echo features) before the global ones
        # the embedding's block structure (NumpyPolicy.__init__): the measurement hidden units read every feature,
        # the global ones only the global features; the measurement and option outputs read only the measurement
        # hidden units, the global token only the global ones
        if not (np.all(emb1[:nm, d: 2 * d] == 0) and np.all(emb2[:d, 5 * d:] == 0)
                and np.all(emb2[d: 2 * d, : 5 * d] == 0)):
            raise ValueError("CompiledPolicy: the reference's embedding weights are not block-diagonal")
        w = {"c1": f["c1"], "cand4": f["cand4"], "sp4": f["sp4"], "emb1m": emb1[:, :d], "emb1g": emb1[:, d: 2 * d],
             "emb2m": emb2[:d, : 5 * d], "emb2mb": emb2[2 * d, : 5 * d], "emb2g": emb2[d: 2 * d, 5 * d:],
             "emb2gb": emb2[2 * d, 5 * d:], "s_opt": f["s_opt"], "s_row": f["s_row"], "s_rowb": f["s_rowb"],
             "s2": f["s2"]}
        parts = [w[k] for k in GLOBAL_KEYS]
        empty = np.zeros((0, 0), _F32)
        for blk in reference.blocks:  # each FF's first layer and residual map in one product: [f1 | res]
            blk = dict(blk, of1res=np.concatenate([blk["of1"], blk["ores"]], 1),
                       mf1res=np.concatenate([blk["mf1"], blk["mres"]], 1))
            parts += [blk.get(k, empty) for k in BLOCK_KEYS]
        layout = np.zeros((len(parts), 3), np.int64)  # offset, rows, columns (vectors as one row)
        off = 0
        for j, a in enumerate(parts):
            a2 = np.atleast_2d(a)
            layout[j] = off, a2.shape[0], a2.shape[1]
            off += a2.size
        self.weights = np.concatenate([np.ascontiguousarray(a, _F32).ravel() for a in parts])
        self.layout = layout
        self.dims = np.array([d, reference.h, len(reference.blocks)], np.int64)
        self.score_bias = reference.score_bias
        self._slot_bias: dict = {}
        self._no_echo = np.zeros((cfg.max_measurements, 0), _F32)  # the echo argument of a network without them

    def slot_bias(self, bias=None) -> np.ndarray:
        """(K + 3,) float32: the score layer's output bias plus ``bias`` (K + 3,) or None, summed in float64 as the
        reference does (cached per bias)."""
        key = None if bias is None else np.asarray(bias).tobytes()
        sb = self._slot_bias.get(key)
        if sb is None:
            K = self.cfg.n_candidates
            full = np.full(K + 3, self.score_bias, np.float64)
            if bias is not None:
                full = full + np.asarray(bias, np.float64)
            sb = self._slot_bias[key] = full.astype(_F32)
        return sb

    def _problem_args(self, problem, big):
        cfg = self.cfg
        n = min(problem.n_measurements, cfg.max_measurements)
        echo = echo_features(problem, cfg.max_measurements)[:n] if cfg.echo else self._no_echo[:n]  # compiled
        return (problem.d2, float(problem.gate), problem.S, problem.innovation, problem.landmark_confirmed, problem.z,
                problem.z_frame, int(problem.frame), problem.can_defer, problem.state_cov, problem.pose_index,
                n, cfg.n_candidates, cfg.max_measurements, float(cfg.gate), float(cfg.range_scale), cfg.max_deferral,
                float(big), echo)

    def problem_inputs(self, problem, big: float = 1e6):
        """:meth:`baselines.fast.NumpyPolicy.problem_inputs` through :func:`problem_features`: the inputs of
        :meth:`forward` and the (n, K) candidate columns."""
        cf, pk, pi, kmax, mf, allowed, cols = problem_features(*self._problem_args(problem, big))
        return dict(cf=cf, pk=pk, pi=pi, kmax=int(kmax), mf=mf, allowed=allowed), cols

    def logits_nk(self, cf, pk, pi, kmax, mf, allowed, meas_mask=None, bias=None) -> np.ndarray:
        """(n, K + 3) logits (masked options at MASKED_LOGIT, ``bias`` added to the others) from the inputs of
        :meth:`forward`."""
        mm = np.ones(mf.shape[0], _F32) if meas_mask is None else np.asarray(meas_mask, _F32)
        return forward_tokens(self.weights, self.layout, self.dims, cf, pk, pi, int(kmax),
                              np.ascontiguousarray(mf, _F32), allowed, mm, self.slot_bias(bias))

    def forward(self, cf, pk, pi, kmax, mf, allowed, meas_mask=None, bias=None) -> np.ndarray:
        """:meth:`baselines.fast.NumpyPolicy.forward`: the (K + 3, n) logits, slot-major."""
        return self.logits_nk(cf, pk, pi, kmax, mf, allowed, meas_mask, bias).T

    def problem_logits(self, problem, bias=None) -> tuple[np.ndarray, np.ndarray]:
        """(n, K + 3) logits of a problem's first n = min(n_measurements, M) measurements and their (n, K)
        candidate columns: :meth:`problem_inputs` and :meth:`logits_nk` in one compiled call."""
        return problem_logits(self.weights, self.layout, self.dims, self.slot_bias(bias),
                              *self._problem_args(problem, 1e6))

    def features(self, obs: dict) -> dict:
        """The inputs of :meth:`forward` from an observation dict (the reference's, in numpy)."""
        return self.reference.features(obs)

    def logits(self, obs: dict, bias=None) -> np.ndarray:
        """(n, K + 3) logits of an observation dict of n slots (no batch axis)."""
        return self.logits_nk(**self.features(obs), bias=bias)


# ---- the problem's inputs ------------------------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
def problem_features(D, gate, S, innovation, confirmed, z, z_frame, frame, can_defer, state_cov, pose_index, n, K,
                     M, net_gate, range_scale, max_deferral, big, echo):
    """The inputs of the forward for the first n measurements of an association problem, as
    :meth:`baselines.fast.NumpyPolicy.problem_inputs` (its docstring and :meth:`~baselines.fast.NumpyPolicy.
    candidate_features`, :meth:`~baselines.fast.NumpyPolicy.measurement_features` and
    :meth:`~baselines.fast.NumpyPolicy.global_features` state the features).

    D (n_all, L) d2, S (n_all, L, 2, 2), innovation (n_all, L, 2), confirmed (L,), z (n_all, 2), z_frame (n_all,),
    can_defer (n_all,), state_cov (d, d), pose_index (3,) the current pose's state entries; gate the problem's
    gate, net_gate the network's (NetConfig.gate, which scales d2), range_scale and max_deferral the network's;
    echo (n, e) the measurements' echo features (:func:`echo_features`, its pairs compiled), e = 0
    for a network without them. Returns cf (P, 11), pk (P,), pi (P,), kmax, mf (n, 8 + e + 7), allowed (kmax + 3, n),
    cols (n, K).

    Candidates: a measurement's gated landmarks (d2 <= gate), nearest first, exact ties to the lower column, the first
    K kept.
    """
    L = confirmed.shape[0]
    f32 = np.float32
    cols = np.full((n, K), -1, np.int64)
    dsel = np.empty((n, K))
    cnt = np.zeros(n, np.int64)
    for i in range(n):  # insertion into the K nearest, stable: a later column goes after an equal d2
        for l in range(L):
            v = D[i, l]
            if not v <= gate:
                continue
            k = cnt[i]
            while k > 0 and dsel[i, k - 1] > v:
                k -= 1
            if k >= K:
                continue
            last = min(cnt[i], K - 1)
            for j in range(last, k, -1):
                dsel[i, j] = dsel[i, j - 1]
                cols[i, j] = cols[i, j - 1]
            dsel[i, k] = v
            cols[i, k] = l
            if cnt[i] < K:
                cnt[i] += 1
    P = 0
    kmax = 0
    for i in range(n):
        P += cnt[i]
        kmax = max(kmax, cnt[i])
    pi = np.empty(P, np.int64)
    pk = np.empty(P, np.int64)
    ll = np.empty(P, np.int64)
    d2o = np.empty(P, f32)
    p = 0
    for i in range(n):
        for k in range(cnt[i]):
            pi[p], pk[p], ll[p] = i, k, cols[i, k]
            d2o[p] = f32(dsel[i, k])
            p += 1
    fgate = f32(net_gate)
    best = np.full(n, f32(10.0))  # the nearest candidate's d2 / gate
    for p in range(P):
        if pk[p] == 0:
            best[pi[p]] = d2o[p] / fgate
    eps = f32(1e-9)
    third = f32(1.0 / CLAMP)
    cf = np.empty((P, N_CAND_FEATURES + 1), f32)
    for p in range(P):
        i, lm = pi[p], ll[p]
        s11 = f32(clip(S[i, lm, 0, 0], -big, big))
        s12 = f32(clip(S[i, lm, 0, 1], -big, big))
        s22 = f32(clip(S[i, lm, 1, 1], -big, big))
        nu0 = f32(clip(innovation[i, lm, 0], -big, big))
        nu1 = f32(clip(innovation[i, lm, 1], -big, big))
        d2 = d2o[p] / fgate
        s11c = max(s11, eps) if s11 == s11 else s11
        l11 = np.sqrt(s11c)
        l21 = s12 / l11
        a = s22 - l21 * l21
        l22 = np.sqrt(max(a, eps) if a == a else a)
        e0 = nu0 / l11  # L^-1 nu: whitened innovation
        cf[p, 0] = e0
        cf[p, 1] = (nu1 - l21 * e0) / l22
        cf[p, 2] = np.log(l11 * l22) * f32(0.2)
        s22c = max(s22, eps) if s22 == s22 else s22
        cf[p, 3] = s12 / np.sqrt(s11c * s22c)
        cf[p, 4] = d2
        cf[p, 5] = np.sqrt(d2)
        cf[p, 6] = f32(1.0) if confirmed[lm] else f32(0.0)
        cf[p, 7] = d2 - best[i]
        for j in range(8):
            cf[p, j] = clip(cf[p, j], CF_LO[j], CF_HI[j])
        # rivals: other measurements of the same frame with this candidate landmark, and the closer ones
        same = 0
        closer = 0
        for q in range(P):
            if ll[q] == lm and pi[q] != i and z_frame[pi[q]] == z_frame[i]:
                same += 1
                if d2o[p] > d2o[q]:
                    closer += 1
        cf[p, 8] = f32(min(same, CLAMP)) * third
        cf[p, 9] = f32(min(closer, CLAMP)) * third
        cf[p, 10] = f32(1.0)
    # global features: log pose std, log map sizes, measurements / M, 1
    g = np.empty(N_GLOBAL_FEATURES + 1, f32)
    for j in range(3):
        std = f32(min(np.sqrt(max(state_cov[pose_index[j], pose_index[j]], 0.0)), big))
        g[j] = np.log(max(std, f32(1e-6))) * f32(0.2)
    conf = 0
    for lm in range(L):
        if confirmed[lm]:
            conf += 1
    g[3] = np.log1p(f32(conf)) * f32(0.2)
    g[4] = np.log1p(f32(L - conf)) * f32(0.2)
    g[5] = n / M
    g[6] = 1.0
    nm = N_MEAS_FEATURES
    ne = echo.shape[1]
    mf = np.empty((n, nm + ne + N_GLOBAL_FEATURES + 1), f32)
    pi_b = f32(math.pi)
    inv_range = f32(1.0 / range_scale)
    inv_age = f32(1.0 / max(max_deferral, 1))
    inv_k = f32(1.0 / K)
    for i in range(n):
        b = f32(z[i, 1])
        b = clip(b, -pi_b, pi_b)
        age = f32(frame - z_frame[i])
        mf[i, 0] = f32(z[i, 0]) * inv_range
        mf[i, 1] = np.cos(b)
        mf[i, 2] = np.sin(b)
        mf[i, 3] = age * inv_age
        mf[i, 4] = f32(1.0) if age == 0 else f32(0.0)
        mf[i, 5] = cnt[i] * inv_k
        mf[i, 6] = min(best[i], f32(1.5))
        mf[i, 7] = f32(1.0) if can_defer[i] else f32(0.0)
        for j in range(ne):
            mf[i, nm + j] = echo[i, j]
        for j in range(N_GLOBAL_FEATURES + 1):
            mf[i, nm + ne + j] = g[j]
    allowed = np.zeros((kmax + 3, n), np.bool_)
    for p in range(P):
        allowed[pk[p], pi[p]] = True
    for i in range(n):
        allowed[kmax, i] = True  # NEW
        allowed[kmax + 1, i] = True  # CLUTTER
        allowed[kmax + 2, i] = can_defer[i]
    return cf, pk, pi, kmax, mf, allowed, cols


# ---- the forward ---------------------------------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
def _w(weights, layout, j):
    """Entry j of the packed weights as a (rows, columns) view."""
    off, r, c = layout[j, 0], layout[j, 1], layout[j, 2]
    return weights[off: off + r * c].reshape((r, c))


@njit(cache=True, error_model="numpy", fastmath=_FAST)
def _add_row(x, b):
    """x += b (one row, broadcast over the rows of x), in place."""
    for r in range(x.shape[0]):
        for j in range(x.shape[1]):
            x[r, j] += b[0, j]


@njit(cache=True, error_model="numpy", fastmath=_FAST)
def _normalise(x):
    """LayerNorm without affine of rows already centred and scaled by 1/sqrt(d), in place: x / sqrt(|x|^2 + eps)."""
    eps = np.float32(1e-5)
    for r in range(x.shape[0]):
        v = np.float32(0.0)
        for j in range(x.shape[1]):
            v += x[r, j] * x[r, j]
        s = np.sqrt(v + eps)
        for j in range(x.shape[1]):
            x[r, j] /= s


@njit(cache=True, error_model="numpy", fastmath=_FAST)
def _ff(z1, f1res, f1b, f2):
    """The FF half of a block side on normalised rows z1 (the reference's NumpyPolicy._ff): the centred LN2 input
    (2 relu(z1 f1 + f1b)) f2 + z1 res, with f1res = [f1 | res] one product."""
    nh = f1b.shape[1]
    p = np.dot(z1, f1res)
    hid = np.empty((z1.shape[0], nh), np.float32)
    for r in range(z1.shape[0]):
        for j in range(nh):
            v = p[r, j] + f1b[0, j]
            hid[r, j] = v + abs(v)  # 2 relu(v), exactly: f2 is halved
    out = np.dot(hid, f2)
    for r in range(z1.shape[0]):
        for j in range(out.shape[1]):
            out[r, j] += p[r, nh + j]
    return out


@njit(cache=True, error_model="numpy", fastmath=_FAST)
def forward_tokens(weights, layout, dims, cf, pk, pi, kmax, mf, allowed, meas_mask, slot_bias):
    """(n, K + 3) logits of :meth:`baselines.fast.NumpyPolicy.forward` (its docstring and the folding in its
    constructor state the network), evaluated over the allowed option tokens only.

    weights, layout: :class:`CompiledPolicy`'s packed weights; dims [d, heads, blocks]; cf (P, 11), pk, pi (P,),
    kmax, mf (n, 8 + e + 7) (C-contiguous; e = 2 with the echo features, else 0), allowed (kmax + 3, n): as the
    reference's inputs; meas_mask (n,) 1 for a real measurement slot; slot_bias (K + 3,) added to each option's
    logit. Masked options get MASKED_LOGIT. The products go to BLAS (``np.dot``), the attention, the normalisations
    and the ReLUs are loops.
    """
    d, h, nb = dims[0], dims[1], dims[2]
    c = d // h
    n = mf.shape[0]
    K = slot_bias.shape[0] - 3
    f32 = np.float32
    out = np.full((n, K + 3), f32(MASKED_LOGIT))
    # the tokens: by measurement, then slot (candidates, NEW, CLUTTER, DEFER)
    T = 0
    for o in range(kmax + 3):
        for i in range(n):
            if allowed[o, i]:
                T += 1
    tok_i = np.empty(T, np.int64)
    tok_o = np.empty(T, np.int64)
    start = np.zeros(n + 1, np.int64)
    t = 0
    for i in range(n):
        start[i] = t
        for o in range(kmax + 3):
            if allowed[o, i]:
                tok_i[t], tok_o[t] = i, o
                t += 1
    start[n] = T
    pair = np.full((max(kmax, 1), n), -1, np.int64)
    for p in range(pk.shape[0]):
        if pk[p] < kmax:
            pair[pk[p], pi[p]] = p

    # ---- embedding: the measurement MLP and the global MLP, then block 0's entry [centred residual | q k v] ------
    c1, cand4, sp4 = _w(weights, layout, 0), _w(weights, layout, 1), _w(weights, layout, 2)
    e1m, e1g = _w(weights, layout, 3), _w(weights, layout, 4)
    e2m, e2mb = _w(weights, layout, 5), _w(weights, layout, 6)
    e2g, e2gb = _w(weights, layout, 7), _w(weights, layout, 8)
    hm = np.dot(mf, e1m)
    for r in range(n):
        for j in range(d):
            hm[r, j] = max(hm[r, j], f32(0.0))
    mrow = np.dot(hm, e2m)  # [measurement token (+ block 0's pool constant) | option row term]
    _add_row(mrow, e2mb)
    hg = np.zeros(d, f32)  # the global MLP, once (every row holds the same global features)
    glob = np.empty((1, d), f32)
    if n:
        for k in range(mf.shape[1]):
            for j in range(d):
                hg[j] += mf[0, k] * e1g[k, j]
    for j in range(d):
        glob[0, j] = e2gb[0, j]
    for k in range(d):
        v = max(hg[k], f32(0.0))
        for j in range(d):
            glob[0, j] += v * e2g[k, j]
    meas = np.ascontiguousarray(mrow[:, :d])
    ncand = 0  # candidate tokens with features
    for t in range(T):
        if tok_o[t] < kmax and pair[tok_o[t], tok_i[t]] >= 0:
            ncand += 1
    cft = np.empty((ncand, cf.shape[1]), f32)
    ct = np.empty(ncand, np.int64)
    q = 0
    for t in range(T):
        if tok_o[t] < kmax and pair[tok_o[t], tok_i[t]] >= 0:
            cft[q] = cf[pair[tok_o[t], tok_i[t]]]
            ct[q] = t
            q += 1
    X = np.empty((T, 4 * d), f32)
    for t in range(T):
        i, o = tok_i[t], tok_o[t]
        for j in range(4 * d):
            X[t, j] = mrow[i, d + j]
        if o >= kmax:
            for j in range(4 * d):
                X[t, j] += sp4[o - kmax, j]
    if ncand:
        hc = np.dot(cft, c1)
        for r in range(ncand):
            for j in range(d):
                hc[r, j] = max(hc[r, j], f32(0.0))
        hc4 = np.dot(hc, cand4)
        for r in range(ncand):
            for j in range(4 * d):
                X[ct[r], j] += hc4[r, j]

    # ---- blocks ----------------------------------------------------------------------------------------------
    a = np.empty((T, d), f32)
    prod = np.empty(d, f32)
    sc = np.empty((h, kmax + 3), f32)
    pooled = np.empty((n, d), f32)
    y = np.empty((n + 1, d), f32)
    for bi in range(nb):
        base = _NG + _NB * bi
        oo, of1res, of1b, of2 = (_w(weights, layout, base), _w(weights, layout, base + 1),
                                 _w(weights, layout, base + 2), _w(weights, layout, base + 3))
        poolz, poolb, Am, cm = (_w(weights, layout, base + 4), _w(weights, layout, base + 5),
                                _w(weights, layout, base + 6), _w(weights, layout, base + 7))
        mo, mf1res, mf1b, mf2 = (_w(weights, layout, base + 8), _w(weights, layout, base + 9),
                                 _w(weights, layout, base + 10), _w(weights, layout, base + 11))
        mln2w, mln2b = _w(weights, layout, base + 12), _w(weights, layout, base + 13)
        last = bi == nb - 1
        # attention among each measurement's options (the scale is in the query weights): the key-query products
        # of all heads in one loop over d, then each head's sum, as the reference's prod and hsum
        for i in range(n):
            t0, t1 = start[i], start[i + 1]
            for t in range(t0, t1):
                for u in range(t0, t1):
                    for j in range(d):
                        prod[j] = X[u, 2 * d + j] * X[t, d + j]
                    for hh in range(h):
                        s = f32(0.0)
                        for cc in range(c):
                            s += prod[hh * c + cc]
                        sc[hh, u - t0] = s
                for hh in range(h):
                    mx = f32(-np.inf)
                    for u in range(t1 - t0):
                        mx = max(mx, sc[hh, u])
                    tot = f32(0.0)
                    for u in range(t1 - t0):
                        sc[hh, u] = np.exp(sc[hh, u] - mx)
                        tot += sc[hh, u]
                    for u in range(t1 - t0):
                        sc[hh, u] /= tot
                for j in range(d):
                    a[t, j] = 0.0
                for u in range(t0, t1):
                    for hh in range(h):
                        pu = sc[hh, u - t0]
                        for cc in range(c):
                            a[t, hh * c + cc] += pu * X[u, 3 * d + hh * c + cc]
        xc = np.dot(a, oo)
        for t in range(T):
            for j in range(d):
                xc[t, j] += X[t, j]
        _normalise(xc)
        z = _ff(xc, of1res, of1b, of2)
        _normalise(z)  # normalised option tokens
        # pool into the measurement tokens
        for i in range(n):
            w = f32(1.0) / f32(start[i + 1] - start[i])
            for j in range(d):
                pooled[i, j] = 0.0
            for t in range(start[i], start[i + 1]):
                for j in range(d):
                    pooled[i, j] += z[t, j] * w
            if bi:  # (block 0's pool constant is in the embedding's bias)
                for j in range(d):
                    meas[i, j] += poolb[0, j]
        pm = np.dot(pooled, poolz)
        for i in range(n):
            for j in range(d):
                meas[i, j] += pm[i, j]
        # attention among the measurements and the global token: Y = [q | k | v (a ones column per head) | residual]
        for j in range(d):
            y[0, j] = glob[0, j]
        for i in range(n):
            for j in range(d):
                y[i + 1, j] = meas[i, j]
        Y = np.dot(y, Am)
        _add_row(Y, cm)
        vw = h * (c + 1)
        r0 = 1 if last else 0  # the last block reads only the measurement tokens' outputs
        nq = n + 1 - r0
        # per head: scores Q K^T and values P V as products over the real slots and the global token
        nk = 1
        for u in range(n):
            if meas_mask[u] > 0:
                nk += 1
        keys = np.empty(nk, np.int64)
        q = 0
        for u in range(n + 1):
            if u == 0 or meas_mask[u - 1] > 0:
                keys[q] = u
                q += 1
        am = np.empty((nq, d), f32)
        qh = np.empty((nq, c), f32)
        kth = np.empty((c, nk), f32)
        vh = np.empty((nk, c), f32)
        for hh in range(h):
            for r in range(nq):
                for cc in range(c):
                    qh[r, cc] = Y[r + r0, hh * c + cc]
            for u in range(nk):
                for cc in range(c):
                    kth[cc, u] = Y[keys[u], d + hh * c + cc]
                    vh[u, cc] = Y[keys[u], 2 * d + hh * (c + 1) + cc]
            sh = np.dot(qh, kth)
            tot = np.empty(nq, f32)
            for r in range(nq):
                mx = f32(-np.inf)
                for u in range(nk):
                    mx = max(mx, sh[r, u])
                t_ = f32(0.0)
                for u in range(nk):
                    e = np.exp(sh[r, u] - mx)
                    sh[r, u] = e
                    t_ += e
                tot[r] = t_
            ah = np.dot(sh, vh)
            for r in range(nq):
                for cc in range(c):
                    am[r, hh * c + cc] = ah[r, cc] / tot[r]
        xm = np.dot(am, mo)
        for r in range(nq):
            for j in range(d):
                xm[r, j] += Y[r + r0, 2 * d + vw + j]
        _normalise(xm)
        zm = _ff(xm, mf1res, mf1b, mf2)
        _normalise(zm)
        if last:
            s_opt, s_row, s_rowb, s2 = (_w(weights, layout, 9), _w(weights, layout, 10), _w(weights, layout, 11),
                                        _w(weights, layout, 12))
            row = np.dot(zm, s_row)
            _add_row(row, s_rowb)
            g = np.dot(z, s_opt)
            for t in range(T):
                i, o = tok_i[t], tok_o[t]
                v = f32(0.0)
                for j in range(d):
                    u = g[t, j] + row[i, j]
                    v += (u + abs(u)) * s2[0, j]  # 2 relu: s2 is halved
                col = o if o < kmax else K + o - kmax
                out[i, col] = v + slot_bias[col]
        else:
            next_z, next_m, next_mb = (_w(weights, layout, base + 14), _w(weights, layout, base + 15),
                                       _w(weights, layout, base + 16))
            for r in range(n + 1):
                for j in range(d):
                    zm[r, j] = zm[r, j] * mln2w[0, j] + mln2b[0, j]
            for j in range(d):
                glob[0, j] = zm[0, j]
            for i in range(n):
                for j in range(d):
                    meas[i, j] = zm[i + 1, j]
            nxt = np.dot(meas, next_m)
            _add_row(nxt, next_mb)
            X = np.dot(z, next_z)
            for t in range(T):
                for j in range(4 * d):
                    X[t, j] += nxt[tok_i[t], j]
    return out


@njit(cache=True, error_model="numpy")
def problem_logits(weights, layout, dims, slot_bias, D, gate, S, innovation, confirmed, z, z_frame, frame, can_defer,
                   state_cov, pose_index, n, K, M, net_gate, range_scale, max_deferral, big, echo):
    """:func:`problem_features` then :func:`forward_tokens`: the (n, K + 3) logits and the (n, K) candidate
    columns."""
    cf, pk, pi, kmax, mf, allowed, cols = problem_features(D, gate, S, innovation, confirmed, z, z_frame, frame,
                                                           can_defer, state_cov, pose_index, n, K, M, net_gate,
                                                           range_scale, max_deferral, big, echo)
    return forward_tokens(weights, layout, dims, cf, pk, pi, kmax, mf, allowed, np.ones(n, np.float32),
                          slot_bias), cols


# ---- the decision rule ---------------------------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
def decide(scores, cols, z_frame, landmark_ids, can_defer, n_measurements, new, clutter, defer):
    """:meth:`baselines.agent.LearnedAgent.act`'s rule on (n, K + 3) scores and (n, K) candidate columns (its
    docstring states it): each measurement's best allowed option; measurements that want a landmark claim it in
    order of their best score (highest first, ties by slot), one landmark per frame, and one whose landmark is taken
    falls back to its next option. Rows past the n slots are CLUTTER. Comparisons only: the same decisions as the
    numpy rule on the same scores (tested)."""
    n, O = scores.shape
    K = O - 3
    out = np.full(n_measurements, clutter, np.int64)
    mx = np.empty(n)
    want = np.zeros(n, np.bool_)
    for i in range(n):
        b = 0
        for c in range(1, O):
            if scores[i, c] > scores[i, b]:
                b = c
        mx[i] = -np.float64(scores[i, b])
        if b < K:
            want[i] = True
        elif b == K:
            out[i] = new
        elif b == K + 2 and can_defer[i]:
            out[i] = defer
    order = np.argsort(mx, kind="mergesort")  # best score first, ties by slot
    taken_f = np.empty(n, np.int64)
    taken_c = np.empty(n, np.int64)
    nt = 0
    s = np.empty(O)
    for i in order:
        if not want[i]:
            continue
        for c in range(O):
            s[c] = scores[i, c]
        while True:
            b = 0
            for c in range(1, O):
                if s[c] > s[b]:
                    b = c
            if b < K:
                col = cols[i, b]
                free = col >= 0
                for t in range(nt):
                    if taken_f[t] == z_frame[i] and taken_c[t] == col:
                        free = False
                if not free:
                    s[b] = -np.inf
                    continue
                taken_f[nt], taken_c[nt] = z_frame[i], col
                nt += 1
                out[i] = landmark_ids[col]
            elif b == K:
                out[i] = new
            elif b == K + 2 and can_defer[i]:
                out[i] = defer
            break
    return out
