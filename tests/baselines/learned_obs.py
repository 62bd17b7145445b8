"""Random observations shaped like the env's, and problems of real episodes, for the network tests."""

from __future__ import annotations

import numpy as np

from baselines.features import RIVAL_KEY, rival_features

M, K = 8, 4
#: two allowed options closer than this may be ordered differently by two forwards (4x their logit tolerance, 1e-4)
NEAR_TIE = 4e-4


def near_tie(scores, tol=NEAR_TIE):
    """Whether two allowed options of a row, or the best options of two rows that want a landmark (the order in
    which they claim landmarks), are within ``tol``: there two forwards that agree to rounding may decide apart."""
    live = scores > -1e8
    top = np.sort(np.where(live, scores, -np.inf), axis=1)
    claim = np.sort(top[scores.argmax(1) < scores.shape[1] - 3, -1])
    return bool(np.any(top[:, -1] - top[:, -2] < tol) or np.any(np.diff(claim) < tol))


def with_echo(obs, rng):
    """The observation with random echo features (counts / CLAMP in [0, 1], d2 / gate in [0, 2]), (0, 2) in empty
    slots as the wrapper gives them."""
    from baselines.features import CLAMP, ECHO_KEY

    echo = np.c_[rng.integers(0, CLAMP + 1, M) / CLAMP, rng.uniform(0, 2, M)].astype(np.float32)
    echo[obs["meas_mask"] == 0] = (0.0, 2.0)
    return dict(obs, **{ECHO_KEY: echo})


def random_problem(rng: np.random.Generator):
    """A random observation (as the env builds it) and its candidate columns; some slots empty, some candidates
    missing, shared landmarks between measurements of the same frame."""
    n = int(rng.integers(1, M + 1))
    L = int(rng.integers(0, 7))
    obs = {
        "meas": np.zeros((M, 3), np.float32), "meas_mask": np.zeros(M, np.int8),
        "cand_innov": np.zeros((M, K, 2), np.float32), "cand_S": np.zeros((M, K, 3), np.float32),
        "cand_d2": np.zeros((M, K), np.float32), "cand_confirmed": np.zeros((M, K), np.int8),
        "cand_mask": np.zeros((M, K), np.int8), "action_mask": np.zeros((M, K + 3), np.int8),
        "pose_std": rng.uniform(0.01, 1.0, 3).astype(np.float32),
        "map_size": rng.integers(0, 50, 2).astype(np.float32),
    }
    cols = np.full((M, K), -1, np.int64)
    obs["action_mask"][:, K + 1] = 1
    obs["meas"][:n] = np.c_[rng.uniform(0, 20, n), rng.uniform(-1.5, 1.5, n), rng.integers(0, 3, n)]
    obs["meas_mask"][:n] = 1
    obs["action_mask"][:n, K] = 1
    obs["action_mask"][:n, K + 2] = rng.integers(0, 2, n)
    for i in range(n):
        k = int(rng.integers(0, min(K, L) + 1))
        if k == 0:
            continue
        cols[i, :k] = rng.choice(L, k, replace=False)
        a, b = rng.uniform(0.01, 0.5, 2)
        c = rng.uniform(-0.9, 0.9) * np.sqrt(a * b)
        obs["cand_S"][i, :k] = np.array([a, c, b], np.float32)
        obs["cand_innov"][i, :k] = rng.normal(0, 0.3, (k, 2))
        obs["cand_d2"][i, :k] = rng.uniform(0, 9, k)
        obs["cand_confirmed"][i, :k] = rng.integers(0, 2, k)
        obs["cand_mask"][i, :k] = 1
        obs["action_mask"][i, :k] = 1
    obs[RIVAL_KEY] = rival_features(obs, cols)
    return obs, cols


def real_oracle_problems(n_steps=60):
    """Problems of two real episodes (MdaDense at clutter 0.05, MdaDynamic), with shared candidates and conflicts."""
    import gymnasium as gym

    import agents
    from slam_gym import Decisions

    out = []
    for env_id, kw, seed in (("SlamGym/MdaDense-v0", dict(clutter_density=0.05), 10001),
                             ("SlamGym/MdaDynamic-v0", {}, 10002)):
        env = gym.make(env_id, episode_steps=n_steps, **kw).unwrapped
        env.reset(seed=seed)
        oracle = agents.make("oracle")
        for _ in range(n_steps):
            out.append(env.problem)
            env.step(Decisions(oracle.act(env.problem, truth=env.oracle_view())))
    return out


def real_deferral_problems(n_steps=40):
    """Problems of two real episodes played by the two-frame expert (baselines.deferral), which defers: measurements
    of two frames pending together, so that the echo features are exercised."""
    import gymnasium as gym

    from baselines.deferral import DeferralExpert
    from slam_gym import Decisions

    out = []
    for env_id, kw, seed in (("SlamGym/MdaDense-v0", dict(clutter_density=0.05), 10005),
                             ("SlamGym/MdaDynamic-v0", {}, 10006)):
        env = gym.make(env_id, episode_steps=n_steps, **kw).unwrapped
        env.reset(seed=seed)
        expert = DeferralExpert()
        for _ in range(n_steps):
            out.append(env.problem)
            env.step(Decisions(expert.act(env.problem, env.oracle_view())))
    return out
