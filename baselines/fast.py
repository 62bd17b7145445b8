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
  the score layer's measurement half are one product; the measurement and global MLPs are two products over
  rows [measurement features | global features | 1]; ReLU is ``y + |y|`` (exactly twice it) with the next weights
  halved; the measurement attention's values carry a ones column, so one product also gives the softmax's sums.

:meth:`NumpyPolicy.problem_inputs` builds the inputs straight from an association problem's gated pairs, with the
values :func:`slam_gym.observation.encode_observation` and :func:`baselines.features.rival_features` give (pinned in the
tests), and for a network that reads them (``NetConfig.echo``) the echo features of
:func:`baselines.features.echo_features`; :meth:`NumpyPolicy.features` builds them from an observation dict.

This is the reference of the forward the agents play with; :class:`baselines.compiled.CompiledPolicy` evaluates its
folded weights with numba kernels, and :func:`baselines.policy.make_policy` picks one of the two.
"""

from __future__ import annotations

import math

import numpy as np

from .features import CLAMP, ECHO_KEY, RIVAL_KEY, echo_features
from .network import MASKED_LOGIT, N_CAND_FEATURES, N_ECHO_FEATURES, N_GLOBAL_FEATURES, N_MEAS_FEATURES, NetConfig

__all__ = ["NumpyPolicy", "CF_LO", "CF_HI"]

_EPS = 1e-9
_LN_EPS = 1e-5
_F32 = np.float32
_MASKED = _F32(MASKED_LOGIT)
#: network feature index of each column of candidate_features' output (so that the clipped ones are adjacent)
_CF_ORDER = (0, 1, 4, 5, 2, 3, 6, 7, 8, 9)
CF_LO = np.array([-5, -5, -5, -1, -np.inf, -np.inf, -np.inf, 0], _F32)  # clip bounds of the first 8 columns
CF_HI = np.array([5, 5, 5, 1, np.inf, np.inf, np.inf, 2], _F32)
_SAFE_EXP = 60.0  # |scores| below this: softmax without the max shift cannot overflow or underflow to an all-zero row

if hasattr(np, "vecdot"):  # numpy >= 2: a ufunc, cheaper per call than einsum
    _rowdot = np.vecdot
else:  # pragma: no cover - numpy 1.26
    def _rowdot(a, b):
        return np.einsum("ij,ij->i", a, b)


class NumpyPolicy:
    """Logits of one observation from an AssociationNet state dict.

    Parameters
    ----------
    cfg : the network's :class:`~baselines.network.NetConfig`
    state_dict : the network's state dict (torch tensors or arrays)
    """

    kernels = "numpy"

    def __init__(self, cfg: NetConfig, state_dict: dict):
        self.cfg = cfg
        #: columns of a measurement row before the global features: its features, then the echo features with echo
        self.n_row = N_MEAS_FEATURES + N_ECHO_FEATURES * bool(cfg.echo)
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
            # each head's values get a ones column: the attention product then also gives the softmax's row sums
            cc = d // h
            wv = np.concatenate([wq[:, 2 * d:].reshape(d, h, cc), np.zeros((d, h, 1))], 2).reshape(d, -1)
            bv = np.concatenate([bq[2 * d:].reshape(h, cc), np.ones((h, 1))], 1).reshape(-1)
            Am.append(np.concatenate([wq[:, :2 * d], wv, C], 1))
            cm.append(np.concatenate([bq[:2 * d], bv, b(f"{pr}.meas_attn.out") @ C]))

        f = {}
        # ---- embedding and block 0's entry ----------------------------------------------------------------------
        # the features carry a ones column, and come in _CF_ORDER
        f["c1"] = np.concatenate([W("cand_in.0")[list(_CF_ORDER)], b("cand_in.0")[None]], 0)
        wm1 = W("meas_in.0")
        wc2, bc2 = W("cand_in.2"), b("cand_in.2")
        wm2, bm2 = W("meas_in.2"), b("meas_in.2")
        wmo, bmo = W("meas_to_opt"), b("meas_to_opt")
        # option token = (candidate MLP output or special embedding) + measurement offset, offset = meas Wmo + bmo
        f["cand4"] = wc2 @ A4[0]
        f["sp4"] = p["special"] @ A4[0] - bc2 @ A4[0]  # bc2 A4 comes back with the row term
        row_b = (bm2 @ wmo + bmo) @ A4[0] + c4[0] + bc2 @ A4[0]
        blocks = [self._block(p, pr, C, rd, W, b) for pr in pre]
        # the measurement and global MLPs in two products over rows [measurement features (and echo features) |
        # global features, 1]: hidden [measurement MLP | global MLP (the same in every row) | 1], then [measurement
        # token (+ block 0's pool constant) | its option row term | global token]
        ng, nr = N_GLOBAL_FEATURES, self.n_row
        e1 = np.zeros((nr + ng + 1, 2 * d + 1))
        e1[:nr, :d] = wm1[:nr]
        e1[nr:-1, :d] = wm1[nr:]
        e1[nr:-1, d:2 * d] = W("glob_in.0")
        e1[-1] = np.concatenate([b("meas_in.0"), b("glob_in.0"), [1.0]])
        e2 = np.zeros((2 * d + 1, 6 * d))
        e2[:d, :d] = wm2
        e2[:d, d:5 * d] = wm2 @ wmo @ A4[0]
        e2[d:2 * d, 5 * d:] = W("glob_in.2")
        e2[-1] = np.concatenate([bm2 + blocks[0]["poolb"], row_b, b("glob_in.2")])
        f["emb1"], f["emb2"] = e1, e2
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
        f["s2"] = W("score.2")[:, 0] * 0.5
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
            # from z1 (LN1 without affine): the FF's hidden pre-activation (x1 = z1 w1 + b1 is LN1's output) with a
            # constant unit 0.5 (-> 1 after y + |y|) that carries the residual's bias, and the centred residual
            blk[f"{s}f1"] = np.concatenate([w1[:, None] * f1, np.zeros((len(w1), 1))], 1)
            blk[f"{s}f1b"] = np.concatenate([b1 @ f1 + fb1, [0.5]])
            blk[f"{s}res"] = w1[:, None] * C
            blk[f"{s}f2"] = np.concatenate([f2 @ C * 0.5, ((b1 + fb2) @ C)[None]], 0)  # reads y + |y| = 2 relu(y)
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
            t = self._tiled[key] = np.tile(vec, (max(rows, 2 * (0 if t is None else t.shape[0]), 64), 1))
        return t[:rows]

    @staticmethod
    def _norm(xc):
        """LayerNorm (no affine) of rows already centred and scaled by 1/sqrt(d): xc / sqrt(var + eps), in place."""
        var = _rowdot(xc, xc)
        var += _F32(_LN_EPS)
        np.sqrt(var, out=var)
        xc /= var[:, None]
        return xc

    def _ff(self, z, blk, s, tiled=False):
        """The FF half of a block side on normalised rows z: the centred LN2 input C (x1 + FF(x1))."""
        rows = z.shape[0]
        hid = z @ blk[f"{s}f1"]
        hid += self._tile((id(blk), s), blk[f"{s}f1b"], rows) if tiled else blk[f"{s}f1b"]
        hid += np.abs(hid)  # 2 relu(hid), exactly; the second layer's weights are halved
        r = hid @ blk[f"{s}f2"]
        r += z @ blk[f"{s}res"]
        return r

    # ---- features (as baselines.network.candidate_features / measurement_features) ------------------------------
    @staticmethod
    def candidate_features(S, nu, d2, confirmed, row_min, rival=None, valid=None):
        """(P, N_CAND_FEATURES + 1) features of P (measurement, candidate) pairs, with a ones column.

        S (P, 3) [S11, S12, S22], nu (P, 2) innovations, d2 (P,) d2 / gate, confirmed (P,), row_min (P,) the
        measurement's best d2 / gate (as the network: over its K slots, empty ones at 10), rival (P, 2) or None,
        valid (P,) the candidate mask or None (all valid); all float32 as the observation holds them."""
        P = d2.shape[0]
        cf = np.empty((P, N_CAND_FEATURES + 1), _F32)  # in _CF_ORDER
        s11 = np.maximum(S[:, 0], _F32(_EPS))
        l11 = np.sqrt(s11)
        l21 = S[:, 1] / l11
        l22 = np.sqrt(np.maximum(S[:, 2] - l21 * l21, _F32(_EPS)))
        np.divide(nu[:, 0], l11, out=cf[:, 0])  # L^-1 nu: whitened innovation, e^T e = d2
        np.divide(nu[:, 1] - l21 * cf[:, 0], l22, out=cf[:, 1])
        np.log(l11 * l22, out=cf[:, 2])
        cf[:, 2] *= _F32(0.2)  # log det S / 5
        np.divide(S[:, 1], np.sqrt(s11 * np.maximum(S[:, 2], _F32(_EPS))), out=cf[:, 3])  # correlation
        cf[:, 4] = d2
        np.sqrt(d2, out=cf[:, 5])
        cf[:, 6] = confirmed
        np.subtract(d2, row_min, out=cf[:, 7])  # d2 above the measurement's best
        clipped = cf[:, :8]
        np.maximum(clipped, CF_LO, out=clipped)
        np.minimum(clipped, CF_HI, out=clipped)
        if rival is None:
            cf[:, 8:10] = 0.0
        else:
            cf[:, 8:10] = rival
        if valid is not None:
            cf[:, :10] *= valid[:, None]
        cf[:, 10] = 1.0
        return cf

    def measurement_features(self, meas, n_cand, best, can_defer, g, meas_mask=None, echo=None):
        """(n, n_row + 7): each measurement's features (with ``echo``, its echo features after them) and the global
        features ``g`` (7,) of :meth:`global_features`. meas (n, 3) [range, bearing, age], n_cand (n,), best (n,)
        best d2 / gate (1.5 without candidates), can_defer (n,) DEFER allowed; meas_mask (n,) or None (all real);
        echo (n, N_ECHO_FEATURES) (:func:`baselines.features.echo_features`), required by an echo network."""
        cfg = self.cfg
        n = meas.shape[0]
        nr = self.n_row
        mf = np.empty((n, nr + N_GLOBAL_FEATURES + 1), _F32)
        mf[:, nr:] = g
        if nr > N_MEAS_FEATURES:
            if echo is None:
                raise ValueError("NumpyPolicy: this network reads the echo features (NetConfig.echo), none given")
            mf[:, N_MEAS_FEATURES:nr] = echo
        mf[:, 0] = meas[:, 0] * _F32(1.0 / cfg.range_scale)
        np.cos(meas[:, 1], out=mf[:, 1])
        np.sin(meas[:, 1], out=mf[:, 2])
        age = meas[:, 2]
        mf[:, 3] = age * _F32(1.0 / max(cfg.max_deferral, 1))
        mf[:, 4] = age == 0
        mf[:, 5] = n_cand * _F32(1.0 / cfg.n_candidates)
        mf[:, 6] = best
        mf[:, 7] = can_defer
        if meas_mask is not None:
            mf[:, :nr] *= meas_mask[:, None]
        return mf

    def global_features(self, pose_std, map_size, n_meas):
        """(N_GLOBAL_FEATURES + 1,): log pose std, log map sizes, measurements / M, and a ones entry."""
        g = np.empty(N_GLOBAL_FEATURES + 1, _F32)
        np.log(np.maximum(pose_std, _F32(1e-6)), out=g[:3])
        np.log1p(map_size, out=g[3:5])
        g[:5] *= _F32(0.2)
        g[5] = n_meas / self.cfg.max_measurements
        g[6] = 1.0
        return g

    def features(self, obs: dict) -> dict:
        """The inputs of :meth:`forward` from an observation dict of n slots (padded slots allowed)."""
        cfg = self.cfg
        K = cfg.n_candidates
        cmask = obs["cand_mask"] > 0
        am = obs["action_mask"] > 0
        tok = cmask | am[:, :K]  # candidate slots with a token (allowed or with features)
        used = np.flatnonzero(tok.any(0))
        kmax = int(used[-1]) + 1 if used.size else 0
        pi, pk = tok[:, :kmax].nonzero()  # by measurement, then slot
        d2 = obs["cand_d2"] / _F32(cfg.gate)
        row_min = np.where(cmask, d2, _F32(10.0)).min(-1)
        rival = obs.get(RIVAL_KEY)
        cf = self.candidate_features(obs["cand_S"][pi, pk].astype(_F32), obs["cand_innov"][pi, pk].astype(_F32),
                                     d2[pi, pk], obs["cand_confirmed"][pi, pk], row_min[pi],
                                     None if rival is None else rival[pi, pk], cmask[pi, pk])
        mm = obs["meas_mask"] > 0
        g = self.global_features(obs["pose_std"], obs["map_size"], mm.sum())
        echo = obs.get(ECHO_KEY) if self.cfg.echo else None
        mf = self.measurement_features(obs["meas"], cmask.sum(-1), np.where(cmask, d2, _F32(1.5)).min(-1),
                                       am[:, -1], g, None if mm.all() else mm, echo)
        allowed = np.concatenate([am[:, :kmax].T, am[:, K: K + 3].T], 0)
        return dict(cf=cf, pk=pk, pi=pi, kmax=kmax, mf=mf, allowed=allowed, meas_mask=None if mm.all() else mm)

    def problem_inputs(self, problem, big: float = 1e6):
        """The inputs of :meth:`forward` straight from an :class:`~slam_gym.problem.AssociationProblem`, and the
        (n, K) landmark column of each candidate slot (-1 where empty), for its first n = min(n_measurements, M)
        measurements.

        The same values as :func:`slam_gym.observation.encode_observation` + :func:`baselines.features.rival_features` +
        :meth:`features` (pinned in tests/baselines/test_fast.py), built from the gated pairs only: at clutter 0.03 a
        measurement has 0.24 gated landmarks on average, so the (n, L) work is one comparison and a ``nonzero``.
        ``big`` is the observation's clipping bound. Candidates are a measurement's K nearest gated landmarks,
        nearest first (exact d2 ties, which the observation leaves to ``argpartition``, go to the lower column).
        """
        cfg = self.cfg
        K, M = cfg.n_candidates, cfg.max_measurements
        n = min(problem.n_measurements, M)
        cols = np.full((n, K), -1, dtype=np.int64)
        if problem.n_landmarks:
            D = problem.d2[:n]
            ii, ll = (D <= problem.gate).nonzero()
        else:
            ii = ll = np.zeros(0, np.int64)
        P = ii.size
        if P:
            dd = D[ii, ll]
            if P > 1:
                order = np.lexsort((dd, ii))  # by measurement, then nearest first (stable: ties by column)
                ii, ll, dd = ii[order], ll[order], dd[order]
                rank = np.arange(P) - ii.searchsorted(ii)
                kmax = int(rank.max()) + 1
                if kmax > K:
                    keep = rank < K
                    ii, ll, dd, rank = ii[keep], ll[keep], dd[keep], rank[keep]
                    P, kmax = ii.size, K
            else:
                rank, kmax = np.zeros(1, np.int64), 1
            cols[ii, rank] = ll
        else:
            dd = np.zeros(0)
            rank = ii
            kmax = 0
        frame = problem.z_frame[:n]
        # per pair, as the observation holds it (float32, clipped; a gated d2 is below the gate, never clipped)
        d2o = dd.astype(_F32)
        Snu = np.empty((P, 5))  # [S11, S12, S22, nu1, nu2]
        Snu[:, :3] = problem.S[ii, ll].reshape(P, 4)[:, [0, 1, 3]]
        Snu[:, 3:] = problem.innovation[ii, ll]
        np.maximum(Snu, -big, out=Snu)
        np.minimum(Snu, big, out=Snu)
        Snu = Snu.astype(_F32)
        d2 = d2o / _F32(cfg.gate)
        best = np.full(n, _F32(10.0))  # the nearest candidate's d2 / gate (rank 0)
        best[ii[rank == 0]] = d2[rank == 0]
        rival = None  # (all zero)
        ls = np.sort(ll)
        if P > 1 and (ls[1:] == ls[:-1]).any():
            # other measurements of the same frame with the same candidate landmark, and the closer ones
            fr = frame[ii]
            same = np.equal.outer(ll, ll)
            same &= np.equal.outer(fr, fr)
            same &= np.not_equal.outer(ii, ii)
            cnt = np.empty((2, P, P), bool)
            cnt[0] = same
            np.greater.outer(d2o, d2o, out=cnt[1])  # [p, q]: q is closer to the landmark than p
            cnt[1] &= same
            rival = np.minimum(np.add.reduce(cnt, 2).T, CLAMP).astype(_F32)  # (P, 2)
            rival *= _F32(1.0 / CLAMP)
        cf = self.candidate_features(Snu[:, :3], Snu[:, 3:], d2, problem.landmark_confirmed[ll], best[ii], rival)
        meas = np.empty((n, 3), _F32)
        meas[:, :2] = problem.z[:n]  # ranges and bearings of a sensor: inside the observation's bound
        b = meas[:, 1]
        np.maximum(b, _F32(-np.pi), out=b)
        np.minimum(b, _F32(np.pi), out=b)
        np.subtract(problem.frame, frame, out=meas[:, 2], casting="unsafe")
        can_defer = problem.can_defer[:n]
        np.minimum(best, _F32(1.5), out=best)
        pidx = problem.pose_index
        var = problem.state_cov[pidx, pidx]
        pose_std = np.minimum(np.sqrt(np.maximum(var, 0.0)), big).astype(_F32)
        conf = int(np.count_nonzero(problem.landmark_confirmed))
        g = self.global_features(pose_std, np.array([conf, problem.n_landmarks - conf], _F32), n)
        echo = echo_features(problem, M)[:n] if self.cfg.echo else None
        mf = self.measurement_features(meas, np.bincount(ii, minlength=n), best, can_defer, g, echo=echo)
        allowed = np.empty((kmax + 3, n), bool)
        allowed[:kmax] = False
        allowed[rank, ii] = True
        allowed[kmax: kmax + 2] = True  # NEW, CLUTTER
        allowed[kmax + 2] = can_defer
        return dict(cf=cf, pk=rank, pi=ii, kmax=kmax, mf=mf, allowed=allowed), cols

    # ---- forward -----------------------------------------------------------------------------------------------
    def forward(self, cf, pk, pi, kmax, mf, allowed, meas_mask=None, bias=None):
        """Logits from :meth:`features`: a (K + 3, n) array (slot-major; ``.T`` is the usual (n, K + 3)) with masked
        options at MASKED_LOGIT and ``bias`` ((K + 3,) or None) added to the others.

        cf (P, 11) features of the candidate tokens at slots ``pk`` of measurements ``pi``; kmax: candidate slots
        kept; mf (n, n_row + 7) measurement (and echo) and global features; allowed (kmax + 3, n) the kept slots'
        action mask (candidates, NEW, CLUTTER, DEFER); meas_mask (n,) marks the real measurement slots (None: all n
        are real)."""
        f, d, h = self.f, self.d, self.h
        K = self.cfg.n_candidates
        n = mf.shape[0]
        O = kmax + 3
        T = O * n
        kb = np.where(np.repeat(allowed, h, axis=1), _F32(0.0), _MASKED)[:, None, :]  # (O, 1, n h): scores' layout
        # pooling weights; CLUTTER is always allowed: no 0 / 0
        wpool = np.divide(allowed, np.add.reduce(allowed, 0, dtype=_F32), dtype=_F32)[:, :, None]
        meas_bias = None
        if meas_mask is not None:
            meas_bias = np.concatenate([[_F32(0.0)], np.where(meas_mask > 0, _F32(0.0), _MASKED)])

        # embedding: the measurement MLP (global features as a per-call bias) and the global MLP
        hm = mf @ f["emb1"]
        np.maximum(hm, _F32(0), out=hm)
        mrow = hm @ f["emb2"]  # [measurement token (+ block 0's pool constant) | option row term | global token]
        meas = mrow[:, :d]
        glob = mrow[:1, 5 * d:]
        # block 0's entry (O, n, 4d): [centred residual | q k v], slot-major; candidate slots without a token are
        # masked, any finite value serves there
        X = self._slot_base(kmax) + mrow[None, :, d: 5 * d]
        if kmax:
            hc = cf @ f["c1"]
            np.maximum(hc, _F32(0), out=hc)
            X[pk, pi] += hc @ f["cand4"]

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
            e = np.matmul(s.reshape(-1, h), self.hexp, out=prod.reshape(-1, d)).reshape(O, O, n, d)  # reuses prod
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
            safe = -_SAFE_EXP < np.minimum.reduce(sm, None) and np.maximum.reduce(sm, None) < _SAFE_EXP
            if meas_bias is not None or not safe:
                if meas_bias is not None:
                    sm += meas_bias
                sm -= np.maximum.reduce(sm, -1, keepdims=True)
            np.exp(sm, out=sm)
            vw = h * (self.c + 1)
            ae = sm @ Y[:, 2 * d: 2 * d + vw].reshape(-1, h, self.c + 1).transpose(1, 0, 2)  # (h, nq, c + 1)
            nq = ae.shape[1]
            am = np.empty((nq, h, self.c), _F32)
            np.divide(ae[..., :-1], ae[..., -1:], out=am.transpose(1, 0, 2))  # softmax normalisation
            xm = am.reshape(nq, d) @ blk["mo"]
            xm += Y[nq0:, 2 * d + vw:]
            zm = self._norm(self._ff(self._norm(xm), blk, "m"))
            if last:
                row = zm @ f["s_row"]
                row += f["s_rowb"]
                hid = (z @ f["s_opt"]).reshape(O, n, d)
                hid += row
                hid += np.abs(hid)  # 2 relu(hid): s2 is halved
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
        logit += self._slot_bias(kmax, bias)[:, None]
        logit = np.where(allowed, logit, _MASKED)
        if kmax == K:
            return logit
        return np.concatenate([logit[:kmax], self._masked_rows(K - kmax, n), logit[kmax:]], 0)

    def _slot_base(self, kmax):
        """(kmax + 3, 1, 4d): block 0's entry without the measurement row term (0 at the candidate slots)."""
        t = self._tiled.get(("base", kmax))
        if t is None:
            t = np.zeros((kmax + 3, 1, 4 * self.d), _F32)
            t[kmax:, 0] = self.f["sp4"]
            self._tiled[("base", kmax)] = t
        return t

    def _slot_bias(self, kmax, bias):
        """(kmax + 3,) the score layer's output bias plus ``bias`` (K + 3,) at the kept slots (cached)."""
        key = (kmax, None if bias is None else bias.tobytes())
        sb = self._tiled.get(key)
        if sb is None:
            K = self.cfg.n_candidates
            full = np.full(K + 3, self.score_bias, np.float64) + (0.0 if bias is None else np.asarray(bias, np.float64))
            sb = self._tiled[key] = np.concatenate([full[:kmax], full[K:]]).astype(_F32)
        return sb

    def _masked_rows(self, rows, n):
        t = self._tiled.get("masked")
        if t is None or t.shape[1] < n:
            t = self._tiled["masked"] = np.full((self.cfg.n_candidates, max(n, self.cfg.max_measurements)), _MASKED)
        return t[:rows, :n]

    def logits(self, obs: dict, bias=None) -> np.ndarray:
        """(n, K + 3) logits of an observation dict of n slots (no batch axis); masked options at MASKED_LOGIT."""
        return self.forward(**self.features(obs), bias=bias).T

    def problem_logits(self, problem, bias=None) -> tuple[np.ndarray, np.ndarray]:
        """(n, K + 3) logits of a problem's first n = min(n_measurements, M) measurements (masked options at
        MASKED_LOGIT, ``bias`` (K + 3,) added to the others) and their (n, K) candidate columns."""
        inputs, cols = self.problem_inputs(problem)
        return self.forward(**inputs, bias=bias).T, cols

