"""Hand-built association problems for the agent tests (no env needed).

:func:`make_problem` computes every pair quantity the way the EKF back-end does (predicted measurement, Jacobians,
innovation with the bearing wrapped, S = H P H^T + R over the joint state, d2, infinite where S is singular).
"""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2

from slam_gym.models import AckermannMotion, RangeBearingSensor
from slam_gym.problem import AssociationProblem, SensorGeometry


def make_problem(state_mean, state_cov, pose_index: dict, landmark_index, z, z_frame, frame: int, R,
                 sensor_model=None, gate_probability: float = 0.99, p_detect: float = 0.9,
                 clutter_density: float = 0.01, landmark_ids=None, confirmed=None, max_deferral: int = 2,
                 max_range: float = 50.0, half_fov: float = np.pi, d2_override=None) -> AssociationProblem:
    """An AssociationProblem from a joint Gaussian and measurements.

    pose_index : {frame: (3,) indices of that frame's pose in the state} (the current frame's and any clones')
    landmark_index : (L, 2) indices of the landmarks in the state
    z : (n, 2) measurements, z_frame : (n,) their frames
    """
    sm = sensor_model or RangeBearingSensor()
    x = np.asarray(state_mean, dtype=float)
    P = np.asarray(state_cov, dtype=float)
    lm_idx = np.asarray(landmark_index, dtype=np.int64).reshape(-1, 2)
    z = np.asarray(z, dtype=float).reshape(-1, 2)
    z_frame = np.asarray(z_frame, dtype=np.int64).reshape(-1)
    R = np.asarray(R, dtype=float)
    n, L = z.shape[0], lm_idx.shape[0]
    lm = x[lm_idx] if L else np.zeros((0, 2))
    z_pose_index = np.array([pose_index[int(f)] for f in z_frame], dtype=np.int64).reshape(n, 3)
    z_pred = np.zeros((n, L, 2))
    H_pose = np.zeros((n, L, 2, 3))
    H_lm = np.zeros((n, L, 2, 2))
    S = np.zeros((n, L, 2, 2))
    for i in range(n):
        if L == 0:
            break
        pidx = z_pose_index[i]
        zp, Hx, Hm = sm.measure(x[pidx], lm)
        z_pred[i], H_pose[i], H_lm[i] = zp, Hx, Hm
        for c in range(L):
            idx = np.concatenate([pidx, lm_idx[c]])
            Hf = np.concatenate([Hx[c], Hm[c]], axis=1)
            S[i, c] = Hf @ P[np.ix_(idx, idx)] @ Hf.T + R
    innov = sm.residual(z[:, None, :], z_pred) if n else np.zeros((0, L, 2))
    det = S[..., 0, 0] * S[..., 1, 1] - S[..., 0, 1] * S[..., 1, 0]
    d2 = np.full((n, L), np.inf)
    ok = det > 0
    if ok.any():
        Sinv = np.linalg.inv(np.where(ok[..., None, None], S, np.eye(2)))
        d2 = np.where(ok, np.einsum("nla,nlab,nlb->nl", innov, Sinv, innov), np.inf)
    if d2_override is not None:
        d2 = np.asarray(d2_override, dtype=float)
    pose_cur = pose_index[int(frame)] if int(frame) in pose_index else np.arange(3)
    sensor = SensorGeometry(max_range=max_range, half_fov=half_fov)
    if L:
        zc = sm.measure(x[pose_cur], lm)[0]
        pd = np.where(sensor.contains(zc), p_detect, 0.0)
    else:
        pd = np.zeros(0)
    area = sensor.area
    return AssociationProblem(
        frame=int(frame), time=0.1 * frame, z=z, z_frame=z_frame,
        can_defer=(frame - z_frame) < max_deferral,
        landmark_ids=np.arange(L, dtype=np.int64) if landmark_ids is None else np.asarray(landmark_ids),
        landmark_confirmed=np.ones(L, dtype=bool) if confirmed is None else np.asarray(confirmed, dtype=bool),
        landmark_mean=lm, landmark_cov=P[lm_idx[:, :, None], lm_idx[:, None, :]] if L else np.zeros((0, 2, 2)),
        state_mean=x, state_cov=P, pose_index=np.asarray(pose_cur), landmark_index=lm_idx,
        z_pose_index=z_pose_index, z_pred=z_pred, innovation=innov, S=S, H_pose=H_pose, H_landmark=H_lm, d2=d2,
        gate=float(chi2.ppf(gate_probability, 2)), R=R, Q=np.diag([0.25, 0.0025]), p_detect=pd,
        clutter_density=clutter_density, clutter_rate=clutter_density * area, sensor=sensor,
        motion_model=AckermannMotion(), sensor_model=sm, max_deferral=max_deferral, dt=0.1,
        controls=np.zeros((0, 2)), control_dts=np.zeros(0),
    )


def single_frame_problem(pose, pose_cov, landmarks, landmark_cov, z, R, **kw) -> AssociationProblem:
    """Current-frame problem: state [pose, landmarks], block-diagonal covariance unless full matrices are given."""
    pose = np.asarray(pose, dtype=float)
    lms = np.asarray(landmarks, dtype=float).reshape(-1, 2)
    L = lms.shape[0]
    x = np.concatenate([pose, lms.reshape(-1)])
    P = np.zeros((3 + 2 * L, 3 + 2 * L))
    P[:3, :3] = pose_cov
    lc = np.asarray(landmark_cov, dtype=float)
    for c in range(L):
        P[3 + 2 * c:5 + 2 * c, 3 + 2 * c:5 + 2 * c] = lc if lc.ndim == 2 else lc[c]
    lm_idx = (3 + np.arange(2 * L)).reshape(L, 2)
    z = np.asarray(z, dtype=float).reshape(-1, 2)
    return make_problem(x, P, {0: np.arange(3)}, lm_idx, z, np.zeros(z.shape[0], np.int64), 0, R, **kw)


def env_problems(env_id: str, steps: int, seed: int, agent_name: str = "oracle", agent_kwargs=None, **env_kwargs):
    """The problems of a short rollout (decisions by the given agent; the oracle by default)."""
    import gymnasium as gym

    import agents
    import slam_gym  # noqa: F401  (registers the env ids)
    from slam_gym.problem import Decisions

    env = gym.make(env_id, episode_steps=steps, **env_kwargs)
    base = env.unwrapped
    agent = agents.make(agent_name, **(agent_kwargs or {}))
    agent.reset(seed=seed)
    env.reset(seed=seed)
    out = []
    done = False
    while not done:
        p = base.problem
        out.append(p)
        if getattr(agent, "uses_truth", False):
            d = agent.act(p, truth=base.oracle_view())
        else:
            d = agent.act(p)
        _, _, term, trunc, _ = env.step(Decisions(np.asarray(d)))
        done = term or trunc
    return out
