"""Learned association agents: a shipped checkpoint of :class:`baselines.network.AssociationNet`, played on CPU.

They follow the agent protocol (``reset``, ``act(problem)``) and see only the association problem: each call
builds the observation with :func:`slam_gym.observation.encode_observation` (plus the rival feature), takes the best
allowed option of every pending measurement and maps the codes back to decisions through the candidate columns.
Loading needs torch only (the checkpoints are plain state dicts; SB3 is not imported).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from slam_gym.observation import encode_observation
from slam_gym.problem import CLUTTER, DEFER, NEW, AssociationProblem

from .features import ECHO_KEY, RIVAL_KEY, echo_features, rival_features

__all__ = ["LearnedAgent", "ImitationAgent", "PPOAgent", "CHECKPOINT_DIR", "checkpoint_path"]

CHECKPOINT_DIR = Path(__file__).resolve().parent / "checkpoints"
_SPECIAL = np.array([NEW, CLUTTER, DEFER], dtype=np.int64)  # decisions of the options K, K + 1, K + 2


def checkpoint_path(algo: str, checkpoint: str) -> Path:
    """A shipped checkpoint by scenario name (``"MdaDense"``, ``"MdaDynamic"``) or a file path."""
    p = Path(checkpoint)
    if p.suffix == ".pt":
        if not p.is_file():
            raise ValueError(f"checkpoint file {p} does not exist")
        return p
    p = CHECKPOINT_DIR / f"{algo}_{checkpoint}.pt"
    if not p.is_file():
        shipped = sorted(q.stem for q in CHECKPOINT_DIR.glob("*.pt"))
        raise ValueError(f"no shipped {algo} checkpoint for {checkpoint!r} ({p}); shipped: {shipped}")
    return p


class LearnedAgent:
    """Plays a checkpoint greedily.

    Parameters
    ----------
    checkpoint : a scenario name of a shipped checkpoint ("MdaDense", "MdaDynamic") or a ``.pt`` path
    threads : torch intra-op threads (set process-wide; 1 keeps a shared machine usable and is the fastest for
        these small problems); used by ``backend="torch"`` only
    assoc_bias : added to the logits of the candidate landmarks before the argmax (a cost-sensitive decision:
        > 0 prefers associating a gated landmark to calling the return clutter); None: the value stored in the
        checkpoint's metadata (chosen on validation seeds, see baselines/checkpoints/README.md), else 0
    backend : "numpy" (default: the folded forward of :mod:`baselines.fast`, the same function as the torch network
        without torch's per-call overhead, several times faster on one observation) or "torch"
    kernels : the folded forward's implementation (``backend="numpy"``), as :func:`baselines.policy.make_policy`:
        "auto" (default: the numba kernels of :mod:`baselines.compiled` where numba imports, else the numpy
        reference with one warning), "numpy" (the reference :class:`baselines.fast.NumpyPolicy`) or "numba"; the
        decisions are the same (the logits agree to float32 rounding)
    """

    algo = "imitation"
    name = "learned"
    #: loading a checkpoint needs torch (the ``learn`` extra); the leaderboard's "*" skips the agent without it
    requires = {"torch": "learn"}

    def __init__(self, checkpoint: str = "MdaDense", threads: int | None = 1, backend: str = "numpy",
                 assoc_bias: float | None = None, kernels: str = "auto"):
        try:
            import torch
        except ImportError as exc:
            raise ImportError(f"the {self.name} agent needs torch to load its checkpoint: "
                              "pip install 'slam-gym[learn]' (the CPU build, pinned)") from exc

        from .policy import KERNELS, make_policy
        from .network import load_checkpoint

        if backend not in ("numpy", "torch"):
            raise ValueError(f"backend must be 'numpy' or 'torch', got {backend!r}")
        if not isinstance(kernels, str) or kernels not in KERNELS:
            raise ValueError(f"kernels must be one of {list(KERNELS)}, got {kernels!r}")
        if backend == "torch" and kernels != "auto":
            raise ValueError(f"kernels={kernels!r} applies to backend='numpy' only (backend='torch' plays the torch "
                             "network)")
        if threads is not None:
            if not (isinstance(threads, int) and threads >= 1):
                raise ValueError(f"threads must be None or an integer >= 1, got {threads!r}")
            torch.set_num_threads(threads)
        self._torch = torch
        self.checkpoint = str(checkpoint_path(self.algo, checkpoint))
        self.net, self.meta = load_checkpoint(self.checkpoint)
        self.M, self.K = self.net.cfg.max_measurements, self.net.cfg.n_candidates
        self.backend = backend
        if assoc_bias is None:
            assoc_bias = float(self.meta.get("assoc_bias", 0.0))
        if not (isinstance(assoc_bias, (int, float)) and np.isfinite(assoc_bias)):
            raise ValueError(f"assoc_bias must be a finite number, got {assoc_bias!r}")
        self.assoc_bias = float(assoc_bias)
        self._bias = np.zeros(self.K + 3, dtype=np.float32)
        self._bias[: self.K] = self.assoc_bias
        self._policy = make_policy(self.net.cfg, self.net.state_dict(), kernels) if backend == "numpy" else None
        #: the folded forward's implementation ("numpy" or "numba"), None when playing through torch
        self.kernels = None if self._policy is None else self._policy.kernels
        self._decide = None
        if self.kernels == "numba":
            from .compiled import decide

            self._decide = decide

    def reset(self, seed: int | None = None) -> None:
        pass  # deterministic and stateless

    def scores(self, problem: AssociationProblem) -> tuple[np.ndarray, np.ndarray]:
        """(n, K + 3) option scores of the pending measurements within the M slots (masked options at -1e9, the
        decision bias added) and the (n, K) candidate columns (-1 where empty)."""
        n = min(problem.n_measurements, self.M)
        if self._policy is not None:  # straight from the problem's gated pairs (same values as the observation)
            if n == 0:
                return np.zeros((0, self.K + 3), dtype=np.float32), np.full((0, self.K), -1, dtype=np.int64)
            return self._policy.problem_logits(problem, bias=self._bias)
        from .network import obs_to_torch

        obs, cols = encode_observation(problem, self.M, self.K)
        obs[RIVAL_KEY] = rival_features(obs, cols)
        if self.net.cfg.echo:
            obs[ECHO_KEY] = echo_features(problem, self.M)
        if n == 0:
            return np.zeros((0, self.K + 3), dtype=np.float32), cols[:0]
        short = {k: (v if k in ("pose_std", "map_size") else v[:n]) for k, v in obs.items()}
        with self._torch.inference_mode():
            logits = self.net(obs_to_torch(short))[0][0].numpy()
        return logits + self._bias, cols[:n]

    def act(self, problem: AssociationProblem) -> np.ndarray:
        """Each measurement's best allowed option; one landmark per frame: measurements claim their options in
        order of confidence (best score first), and one whose landmark is taken falls back to its next option
        (:meth:`decide_reference`; with the compiled forward, :func:`baselines.compiled.decide`, the same rule)."""
        scores, cols = self.scores(problem)
        if self._decide is not None:
            return self._decide(scores, cols, problem.z_frame, problem.landmark_ids, problem.can_defer,
                                problem.n_measurements, NEW, CLUTTER, DEFER)
        return self.decide_reference(problem, scores, cols)

    def decide_reference(self, problem: AssociationProblem, scores: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """The decision rule of :meth:`act` in numpy, on (n, K + 3) scores and (n, K) candidate columns of the
        first n measurements (:meth:`scores`)."""
        K = self.K
        out = np.full(problem.n_measurements, CLUTTER, dtype=np.int64)  # beyond the M slots: CLUTTER
        n = scores.shape[0]
        if n == 0:
            return out
        best = scores.argmax(axis=1)
        is_lm = best < K
        # options K, K + 1, K + 2: NEW, CLUTTER, DEFER (DEFER only where allowed, as the greedy rule below)
        out[:n] = _SPECIAL[np.maximum(best - K, 0)]
        out[:n][(best == K + 2) & ~problem.can_defer[:n]] = CLUTTER
        if not is_lm.any():
            return out
        claim = np.flatnonzero(is_lm)
        lm_col = cols[claim, best[claim]]
        # Fast path: when no two measurements of one frame pick the same landmark, every measurement simply takes
        # its best option, which is what the greedy loop below gives too (nothing is ever taken from it).
        keys = np.sort(problem.z_frame[claim] * (problem.n_landmarks + 1) + lm_col)
        if lm_col.min() >= 0 and not (keys[1:] == keys[:-1]).any():
            out[claim] = problem.landmark_ids[lm_col]
            return out
        # A measurement whose best option is NEW, CLUTTER or DEFER takes no landmark and is never refused it: only
        # the ones that want a landmark go through the greedy loop, in the same order as all would.
        out[claim] = CLUTTER
        claim = claim[np.argsort(-scores[claim].max(axis=1), kind="stable")]
        taken: set[tuple[int, int]] = set()
        for i in claim:
            s = scores[i].astype(np.float64)
            while True:
                c = int(s.argmax())  # masked options stay at -1e9: never chosen while another is allowed
                if c < K:
                    key = (int(problem.z_frame[i]), int(cols[i, c]))
                    if cols[i, c] < 0 or key in taken:
                        s[c] = -np.inf
                        continue
                    taken.add(key)
                    out[i] = problem.landmark_ids[cols[i, c]]
                elif c == K:
                    out[i] = NEW
                elif c == K + 2 and problem.can_defer[i]:
                    out[i] = DEFER
                break
        return out


class ImitationAgent(LearnedAgent):
    """The imitation (behaviour cloning + DAgger) policy; see :mod:`baselines.imitation`."""

    algo = "imitation"
    name = "learned-imitation"


class PPOAgent(LearnedAgent):
    """The MaskablePPO policy (fine-tuned from the imitation policy); see :mod:`baselines.ppo`."""

    algo = "ppo"
    name = "learned-ppo"
