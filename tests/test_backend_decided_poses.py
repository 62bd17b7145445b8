"""``EkfSlamBackend.record_decided_poses``: the posterior of each frame's pose once decided (MDA paper Fig. 9).

The reference is the monkeypatch the Fig. 9 script used before the back-end reported it: ``_remove_indices`` wrapped
to read each pose clone just before it is marginalised, ``apply`` wrapped to read the current pose when the frame
defers nothing. The report must give the same frames and bit for bit the same values.
"""

import gymnasium as gym
import numpy as np
import pytest

from slam_gym import registry
from slam_gym.evaluation import run_episode


def _hook_decided_poses(backend, store: dict) -> None:
    """The Fig. 9 script's monkeypatch (scripts/_assoc_runs.py before the back-end reported the poses)."""
    orig_remove = backend._remove_indices
    orig_apply = backend.apply

    def remove(idx):
        idx = set(int(i) for i in np.atleast_1d(idx))
        for f, ci in list(backend.clones.items()):
            if int(ci[0]) in idx:
                store[int(f)] = float(backend.x[ci[0]])
        return orig_remove(np.fromiter(idx, dtype=np.int64) if idx else np.zeros(0, np.int64))

    def apply(decisions):
        out = orig_apply(decisions)
        if not np.any(backend.pframe == backend.frame):
            store[int(backend.frame)] = float(backend.x[0])
        return out

    backend._remove_indices = remove
    backend.apply = apply


@pytest.mark.parametrize("agent", ["mda", "nn"])  # mda defers (pose clones), nn never does
def test_decided_poses_equal_the_old_hook(agent):
    kwargs = dict(moving_object_density=0.01, episode_steps=40)
    hooked, reported = gym.make("SlamGym/MdaDynamic-v0", **kwargs), gym.make("SlamGym/MdaDynamic-v0", **kwargs)
    store: dict = {}
    _hook_decided_poses(hooked.unwrapped.backend, store)
    reported.unwrapped.backend.record_decided_poses = True
    rows = [run_episode(env, registry.make(agent), seed=3) for env in (hooked, reported)]
    decided = reported.unwrapped.backend.decided_poses
    assert rows[0]["missed_assoc_pct"] == rows[1]["missed_assoc_pct"]
    assert sorted(decided) == sorted(store) == list(range(40))  # every frame once, the last one included
    assert all(decided[f][0] == store[f] for f in store)  # bit for bit
    assert all(decided[f].shape == (3,) for f in decided)
    if agent == "mda":
        # a deferring agent's frame posterior is its clone, updated after the step: not the pose the env logged
        est = np.asarray(reported.unwrapped.est_path)
        assert any(decided[f][0] != est[f, 0] for f in range(39))
    else:
        np.testing.assert_array_equal([decided[f] for f in range(40)], reported.unwrapped.est_path)


def test_decided_poses_off_by_default_and_cleared_by_reset():
    env = gym.make("SlamGym/MdaDynamic-v0", episode_steps=10)
    backend = env.unwrapped.backend
    run_episode(env, registry.make("mda"), seed=0)
    assert backend.record_decided_poses is False and backend.decided_poses == {}
    backend.record_decided_poses = True
    run_episode(env, registry.make("mda"), seed=0)
    assert sorted(backend.decided_poses) == list(range(10))
    env.reset(seed=1)
    assert backend.decided_poses == {}
