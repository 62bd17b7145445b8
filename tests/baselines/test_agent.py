"""The shipped checkpoints: loaded and played by the learned agents, with stable-baselines3 blocked from import."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("torch")

from baselines.agent import CHECKPOINT_DIR  # noqa: E402

SHIPPED = sorted(CHECKPOINT_DIR.glob("*.pt"))


@pytest.fixture
def no_sb3(monkeypatch):
    """stable_baselines3 and sb3_contrib unimportable; baselines re-imported under that condition."""
    for mod in list(sys.modules):
        if mod.split(".")[0] in ("stable_baselines3", "sb3_contrib", "baselines"):
            monkeypatch.delitem(sys.modules, mod)
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)
    monkeypatch.setitem(sys.modules, "sb3_contrib", None)
    with pytest.raises(ImportError):
        import stable_baselines3  # noqa: F401


@pytest.mark.parametrize("name,scenario,env_id", [
    ("learned-imitation", "MdaDense", "SlamGym/MdaDense-v0"),
    ("learned-ppo", "MdaDense", "SlamGym/MdaDense-v0"),
    ("learned-imitation", "MdaDynamic", "SlamGym/MdaDynamic-v0"),
    ("learned-ppo", "MdaDynamic", "SlamGym/MdaDynamic-v0"),
])
def test_shipped_checkpoint_plays_an_episode_without_sb3(no_sb3, name, scenario, env_id):
    import gymnasium as gym

    import agents
    from slam_gym.evaluation import run_episode

    if not (CHECKPOINT_DIR / f"{name.split('-')[1]}_{scenario}.pt").is_file():
        pytest.fail(f"checkpoint for {name} / {scenario} is not shipped in {CHECKPOINT_DIR}")
    agent = agents.make(name, checkpoint=scenario)
    env = gym.make(env_id, episode_steps=30)
    row = run_episode(env, agent, seed=10000)
    assert row["steps"] == 30
    assert row["n_invalid"] == 0 and row["n_gated_out"] == 0  # only gated candidates are ever chosen
    assert np.isfinite(row["pos_rmse"])
    assert "stable_baselines3" not in sys.modules or sys.modules["stable_baselines3"] is None


def test_shipped_checkpoints_are_small():
    assert SHIPPED, f"no checkpoints in {CHECKPOINT_DIR}"
    for p in SHIPPED:
        assert p.stat().st_size < 5e6, p
        assert (p.with_suffix(".cmd.txt")).is_file(), f"{p.name}: the training command is not written next to it"


def test_unknown_checkpoint_is_refused():
    from baselines.agent import ImitationAgent

    with pytest.raises(ValueError, match="no shipped imitation checkpoint"):
        ImitationAgent(checkpoint="Nowhere")


def test_slam_gym_imports_neither_torch_nor_baselines():
    code = ("import sys, slam_gym, slam_gym.cli, slam_gym.env; slam_gym.cli.build_parser(); "
            "assert 'torch' not in sys.modules and 'baselines' not in sys.modules, sorted(sys.modules)")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_cli_train_passes_its_arguments_through(capsys):
    from slam_gym.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["train", "--help"])
    assert exc.value.code == 0
    assert "--algo" in capsys.readouterr().out


def _greedy_reference(agent, problem, scores, cols):
    """The documented rule, written out: measurements claim options best score first; a landmark already taken in
    that frame falls back to the measurement's next option."""
    from slam_gym.problem import CLUTTER, DEFER, NEW

    K = agent.K
    out = np.full(problem.n_measurements, CLUTTER, dtype=np.int64)
    taken = set()
    for i in sorted(range(scores.shape[0]), key=lambda i: -scores[i].max()):
        for c in np.argsort(-scores[i].astype(np.float64), kind="stable"):
            if c < K:
                key = (int(problem.z_frame[i]), int(cols[i, c]))
                if cols[i, c] < 0 or key in taken:
                    continue
                taken.add(key)
                out[i] = problem.landmark_ids[cols[i, c]]
            elif c == K:
                out[i] = NEW
            elif c == K + 2 and problem.can_defer[i]:
                out[i] = DEFER
            break
    return out


def test_act_takes_each_landmark_once_per_frame_by_confidence(monkeypatch):
    """Real problems, real and then doctored scores (two measurements of a frame wanting one landmark): ``act`` gives
    what the greedy rule gives, on the fast path (no conflict) and on the slow one."""
    import gymnasium as gym

    import agents
    from slam_gym import Decisions

    agent = agents.make("learned-imitation")
    env = gym.make("SlamGym/MdaDense-v0", clutter_density=0.05, episode_steps=200).unwrapped
    env.reset(seed=10001)
    oracle = agents.make("oracle")
    for _ in range(120):  # build a map first: shared candidates need several landmarks in view
        env.step(Decisions(oracle.act(env.problem, truth=env.oracle_view())))
    conflicts = 0
    for _ in range(60):
        problem = env.problem
        scores, cols = agent.scores(problem)
        np.testing.assert_array_equal(agent.act(problem), _greedy_reference(agent, problem, scores, cols))
        # doctor the scores: every measurement of the frame that has a shared candidate landmark wants it most
        n = scores.shape[0]  # cols has M rows; the first n are the pending measurements
        live = cols[:n]
        shared = [c for c in np.unique(live[live >= 0]) if int((live == c).any(axis=1).sum()) >= 2]
        if shared:
            target = shared[0]
            doctored = scores.copy()
            for i in np.flatnonzero((live == target).any(axis=1)):
                doctored[i, int(np.flatnonzero(live[i] == target)[0])] = 50.0 + i
            same_frame = problem.z_frame[:n][(live == target).any(axis=1)]
            conflicts += int(np.unique(same_frame).size < same_frame.size)
            monkeypatch.setattr(agent, "scores", lambda p, s=doctored, c=cols: (s, c))
            got = agent.act(problem)
            monkeypatch.undo()
            np.testing.assert_array_equal(got, _greedy_reference(agent, problem, doctored, cols))
            ids = got[got >= 0]
            frames = problem.z_frame[got >= 0]
            assert len(set(zip(frames.tolist(), ids.tolist()))) == ids.size  # each landmark once per frame
        env.step(Decisions(oracle.act(problem, truth=env.oracle_view())))
    assert conflicts > 0  # the slow path was exercised
