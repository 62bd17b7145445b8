"""The one-dimensional examples of the innovation-projection paper (Joerger and Hassani, Fig. 1-2): a sensor on a
line ranges to two or three equally spaced landmarks; the Monte Carlo probability of correct association P(CA) of
the IP criterion (eq. 10), against its lower bound (eq. 17-20) and the NIS bound (eq. 4-5).

z_j = p_j - x + v_j with v_j ~ N(0, sigma_v^2) and the state prediction x_bar = x + eps, eps ~ N(0, P) (the paper
calls P "inconsequential": 1 here, with sigma_v = 1). The spacing is set so that the exact P(CA) is the paper's
87 % (two landmarks: Phi(s / (sqrt(2) sigma_v)) = 0.87) and 88.2 % (three: both adjacent gaps keep their sign).
The criteria and bounds are the ``ip`` agent's own (``ip_direction``, ``ip_bound``, ``nis_bound``). Writes
``ip_examples.csv`` and ``ip_examples.md``; ``--samples`` Monte Carlo draws from a generator seeded by ``--seed``.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from . import Entry
from .common import markdown_table, positive_int, write_csv, write_markdown

__all__ = ["ENTRY", "run", "one_d", "spacing_for", "PAPER", "SIGMA_V", "P_STATE"]

SIGMA_V = 1.0  #: measurement noise std [m]
P_STATE = 1.0  #: variance of the state prediction [m^2]
#: landmarks -> (target P(CA), the paper's Monte Carlo, IP bound and NIS bound [%])
PAPER = {2: (0.87, 87.0, 86.9, 26.0), 3: (0.882, 88.2, 88.0, 35.5)}
_NAMES = {2: "two landmarks", 3: "three landmarks"}


def spacing_for(n_landmarks: int) -> float:
    """The landmark spacing [m] whose exact P(CA) is the paper's (:data:`PAPER`)."""
    from scipy.optimize import brentq
    from scipy.stats import multivariate_normal, norm

    target = PAPER[n_landmarks][0]
    if n_landmarks == 2:
        return float(np.sqrt(2) * SIGMA_V * norm.ppf(target))
    cov = SIGMA_V**2 * np.array([[2.0, -1.0], [-1.0, 2.0]])  # of (v2 - v1, v3 - v2)
    exact = lambda s: float(multivariate_normal(np.zeros(2), cov).cdf(np.array([s, s])))  # noqa: E731
    return brentq(lambda s: exact(s) - target, 0.5, 5.0)


def one_d(ip_agent, n_landmarks: int, spacing: float, samples: int, seed: int = 0) -> dict:
    """Monte Carlo P(CA) of the IP and NIS criteria and the bounds, with the kernel of ``ip_agent``.

    Returns ``mc_ip``, ``mc_nis`` (fractions of samples where each criterion picks the correct association),
    ``same`` (both criteria chose alike in every sample), ``ip17`` and ``ip19`` (the IP bound with the true and with
    the predicted mean) and ``nis``.
    """
    rng = np.random.default_rng(seed)
    p = spacing * np.arange(n_landmarks)
    h = p[:, None]  # h(x) at x = 0, (k, 1)
    perms = np.array(list(itertools.permutations(range(n_landmarks))))  # identity first: the correct association
    wrong = perms[1:]
    V = SIGMA_V**2 * np.eye(n_landmarks)
    H = -np.ones((n_landmarks, 1))
    Y = V + P_STATE * H @ H.T
    g = ip_agent.ip_direction(wrong, h, Y)  # eq. 9-10 with the reference ordering
    eps = rng.normal(0.0, np.sqrt(P_STATE), samples)
    z = p[None, :] + rng.normal(0.0, SIGMA_V, (samples, n_landmarks))
    hb = p[None, :] - eps[:, None]
    gam = np.stack([z[:, q] - hb for q in perms], axis=1)  # (samples, hypotheses, k): A_i z - h(x_bar)
    ip_choice = np.argmin(gam @ g, axis=1)
    Yi = np.linalg.inv(Y)
    nis_choice = np.argmin(np.einsum("sqa,ab,sqb->sq", gam, Yi, gam), axis=1)
    return {
        "mc_ip": float(np.mean(ip_choice == 0)),
        "mc_nis": float(np.mean(nis_choice == 0)),
        "same": bool(np.all(ip_choice == nis_choice)),
        "ip17": ip_agent.ip_bound(wrong, g, h, V)[0],
        "ip19": ip_agent.ip_bound(wrong, g, h, Y)[0],
        "nis": ip_agent.nis_bound(wrong, h, Y, n_states=1),
    }


def add_options(p) -> None:
    p.add_argument("--samples", type=positive_int, default=None, help="Monte Carlo samples per example")
    p.add_argument("--seed", type=int, default=0, help="seed of the Monte Carlo generator")


def run(out_dir: Path, quick: bool, *, command: str | None = None, samples: int, seed: int) -> dict:
    from .. import registry

    out_dir = Path(out_dir)
    agent = registry.make("ip")
    rows = []
    for n in (2, 3):
        s = spacing_for(n)
        r = one_d(agent, n, s, samples, seed)
        _, mc, ipb, nis = PAPER[n]
        rows.append(dict(example=_NAMES[n], landmarks=n, spacing=s, samples=samples, seed=seed, mc_ip=r["mc_ip"],
                         mc_nis=r["mc_nis"], same_choices=r["same"], ip_bound_eq17=r["ip17"],
                         ip_bound_eq19=r["ip19"], nis_bound=r["nis"], paper_mc_pct=mc, paper_ip_pct=ipb,
                         paper_nis_pct=nis))
    out_dir.mkdir(parents=True, exist_ok=True)
    write_csv(out_dir / "ip_examples.csv", rows)
    table = markdown_table(
        ["example", "Monte Carlo P(CA)", "IP bound (eq. 17-20)", "NIS bound (eq. 4-5)", "paper (MC / IP / NIS)"],
        [[r["example"], f"{100 * r['mc_ip']:.1f} %", f"{100 * r['ip_bound_eq17']:.1f} %",
          f"{100 * r['nis_bound']:.1f} %", f"{r['paper_mc_pct']:g} / {r['paper_ip_pct']:g} / {r['paper_nis_pct']:g}"]
         for r in rows])
    body = (f"# IP paper, 1-D examples\n\n{samples:,} Monte Carlo samples (seed {seed}); the IP and NIS criteria "
            f"choose alike in every sample: {all(r['same_choices'] for r in rows)} (ip_examples.csv).\n\n{table}\n")
    write_markdown(out_dir / "ip_examples.md", body, command or "")
    print(body)
    return {"rows": rows}


ENTRY = Entry(name="ip-examples", kind="reproduce", run=run, add_options=add_options, has_plot=False,
              description="IP paper's 1-D examples: Monte Carlo P(CA) against the IP and NIS bounds",
              sizes={"samples": (200_000, 20_000)})
