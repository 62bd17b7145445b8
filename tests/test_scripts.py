"""Argument handling of the scripts in scripts/: bad arguments give an argparse error (exit 2, one line naming the
option) before anything runs or is written (review findings 3 and 15)."""

import importlib
import math
from pathlib import Path

import pandas as pd
import pytest

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


@pytest.fixture
def script(monkeypatch):
    monkeypatch.syspath_prepend(str(SCRIPTS))
    return importlib.import_module


def _argparse_error(capsys, call, *fragments):
    with pytest.raises(SystemExit) as exc:
        call()
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert ": error: " in err and "Traceback" not in err
    for f in fragments:
        assert f in err, err
    return err


@pytest.mark.parametrize("text", ["5:2", "3:3", "abc", "1:2:3", "1,x", "-2,1", "1,1", "a:b"])
def test_parse_seeds_refuses_bad_text(script, text):
    with pytest.raises(ValueError):
        script("compare_agents").parse_seeds(text)


@pytest.mark.parametrize("text, seeds", [("0:3", [0, 1, 2]), ("10000:10002", [10000, 10001]), ("4", [4]),
                                         ("7,2,5", [7, 2, 5]), (" 1:3 ", [1, 2])])
def test_parse_seeds_valid(script, text, seeds):
    assert script("compare_agents").parse_seeds(text) == seeds


@pytest.mark.parametrize("seeds", ["5:2", "abc", "1:2:3"])
def test_compare_agents_bad_seeds(script, capsys, tmp_path, seeds):
    out = tmp_path / "cmp.csv"
    main = script("compare_agents").main
    _argparse_error(capsys, lambda: main(["--env", "SlamGym/MdaCircle-v0", "--agents", "nn", "--seeds", seeds,
                                          "--env-kwarg", "episode_steps=3", "--out", str(out)]), "--seeds")
    assert not out.exists()


def test_time_agents_bad_seeds(script, capsys):
    main = script("time_agents").main
    _argparse_error(capsys, lambda: main(["--env", "SlamGym/MdaCircle-v0", "--agents", "nn", "--seeds", "3:3",
                                          "--env-kwarg", "episode_steps=3"]), "--seeds", "0 <= A < B")


def test_compare_agents_keeps_rows_of_the_same_comparison_only(script, capsys, tmp_path):
    main = script("compare_agents").main
    out = tmp_path / "cmp.csv"

    def run(*agents_and_extra, env="SlamGym/MdaCircle-v0", seeds="0:2"):
        return main(["--env", env, "--seeds", seeds, "--env-kwarg", "episode_steps=3", *agents_and_extra[1:],
                     "--out", str(out), "--agents", *agents_and_extra[0].split()])

    assert run("nn") == 0
    first = out.read_bytes()
    # another env, other seeds, other env parameters: refused before anything runs, the file untouched
    _argparse_error(capsys, lambda: run("jcbb", env="SlamGym/MdaDense-v0"), "--out", "another comparison",
                    "SlamGym/MdaDense-v0", "use another --out")
    _argparse_error(capsys, lambda: run("jcbb", seeds="5:8"), "another comparison", "seeds")
    _argparse_error(capsys, lambda: run("jcbb", "--env-kwarg", "clutter_density=0.02"), "another comparison",
                    "env parameters")
    assert out.read_bytes() == first
    # the same comparison: the other agent's rows are kept, as before
    assert run("jcbb") == 0
    rows = pd.read_csv(out)
    assert sorted(set(zip(rows.agent, rows.seed))) == [("jcbb", 0), ("jcbb", 1), ("nn", 0), ("nn", 1)]
    assert set(rows.env_id) == {"SlamGym/MdaCircle-v0"}
    # rerunning every agent of the file on another env keeps nothing old, so nothing mixes: allowed, as before
    assert run("nn jcbb", env="SlamGym/MdaDense-v0") == 0
    assert set(pd.read_csv(out).env_id) == {"SlamGym/MdaDense-v0"}


def test_compare_agents_out_that_is_not_a_csv(script, capsys, tmp_path):
    out = tmp_path / "cmp.csv"
    out.write_text("")
    main = script("compare_agents").main
    _argparse_error(capsys, lambda: main(["--env", "SlamGym/MdaCircle-v0", "--agents", "nn", "--seeds", "0:1",
                                          "--out", str(out)]), "--out", "not a comparison CSV")
    assert out.read_text() == ""


@pytest.mark.parametrize("argv, fragment", [
    (["--runs", "0"], "--runs"),
    (["--steps", "0"], "--steps"),
    (["--densities", "abc"], "--densities"),
    (["--densities", "0.01,-1"], "--densities"),
    (["--agents", "nn,foo"], "unknown agent(s) ['foo']"),
])
def test_reproduce_mda_fig7_bad_arguments_write_nothing(script, capsys, tmp_path, argv, fragment):
    out = tmp_path / "f7"
    main = script("reproduce_mda_fig7").main
    _argparse_error(capsys, lambda: main(["--out", str(out), "--runs", "1", "--steps", "5", "--densities", "0.01",
                                          *argv]), fragment)
    assert not out.exists()


def test_evaluate_real_data_robot_out_of_range(script, capsys, tmp_path):
    out = tmp_path / "rd"
    main = script("evaluate_real_data").main
    _argparse_error(capsys, lambda: main(["--robots", "9", "--datasets", "mrclam", "--agents", "nn", "--out",
                                          str(out)]), "--robots", "9")
    assert not out.exists()


@pytest.mark.parametrize("argv, fragment", [(["--episodes", "0"], "--episodes"), (["--steps", "1"], "--steps"),
                                            (["--agents", "nn", "nope"], "nope")])
def test_compare_kernels_bad_arguments(script, capsys, argv, fragment):
    _argparse_error(capsys, lambda: script("compare_kernels").main(argv), fragment)


def test_compare_kernels_counts_identical_episodes(script, capsys):
    pytest.importorskip("numba")
    script("compare_kernels").main(["--episodes", "1", "--steps", "6", "--agents", "nn"])
    rows = capsys.readouterr().out.strip().splitlines()[1:]
    assert [r.split()[:3] for r in rows] == [[env, "nn", "1/1"] for env in ("MdaCircle", "MdaDense", "MdaDynamic")]


@pytest.mark.parametrize("argv, fragment", [(["--episodes", "0"], "--episodes"), (["--kernels", "cuda"], "--kernels")])
def test_bench_env_bad_arguments(script, capsys, argv, fragment):
    _argparse_error(capsys, lambda: script("bench_env").main(argv), fragment)


def test_reproduce_mda_fig7_paired_differences(script):
    """The paired table takes a - b over the seeds both agents ran, in the paper's order (MDA < JCBB < NN), and
    says 'below' only when a is under b by more than two standard errors."""
    import numpy as np

    f = script("reproduce_mda_fig7").paired_differences
    missed = {"nn": [2.0, 2.2, 2.1, 1.9], "jcbb": [1.5, 1.9, 1.5, 1.7], "mda": [1.6, 1.8, 1.6, 1.8]}
    rows = [dict(param=0.03, label=a, seed=s, missed_assoc_pct=v) for a, vs in missed.items()
            for s, v in enumerate(vs)]
    rows.append(dict(param=0.03, label="nn", seed=9, missed_assoc_pct=50.0))  # no partner: must not count
    out = f(pd.DataFrame(rows), ["nn", "jcbb", "mda"])
    assert [(r.a, r.b) for r in out.itertuples()] == [("mda", "jcbb"), ("mda", "nn"), ("jcbb", "nn")]
    for r in out.itertuples():
        d = np.subtract(missed[r.a], missed[r.b])
        assert r.seeds == 4
        assert r.a_minus_b_mean == pytest.approx(d.mean())
        assert r.a_minus_b_se == pytest.approx(d.std(ddof=1) / 2.0)
    below = {(r.a, r.b): r.below for r in out.itertuples()}
    # jcbb - nn = -0.40 (se 0.091) and mda - nn = -0.35 (se 0.087): below; mda - jcbb = +0.05: not below
    assert below == {("mda", "jcbb"): False, ("mda", "nn"): True, ("jcbb", "nn"): True}
    assert f(pd.DataFrame(rows[:1]), ["nn"]).empty


def test_pilot_figures_give_the_seeds_from_the_paired_standard_deviation(script):
    pilot = script("pilot_leaderboard")

    def row(agent, seed, missed, reference=False):
        return {"env_id": "SlamGym/MdaDense-v0", "env_params": {"clutter_density": 0.1}, "agent": agent,
                "seed": seed, "missed_assoc_pct": missed, "reference": reference, "error": None, "cpu_s": 2.0}

    # x < y < z by their means; y - x = (0.1, 0.3, 0.2, 0.4): sd 0.1291; z - y = (1, -1, 1, -1) + 1: sd 1.1547;
    # w decides as z on every seed: identical; the oracle is a reference and stays out
    x = [1.0, 2.0, 3.0, 4.0]
    y = [v + d for v, d in zip(x, (0.1, 0.3, 0.2, 0.4))]
    z = [v + 1 + d for v, d in zip(y, (1, -1, 1, -1))]
    rows = [row(a, s, v) for a, vals in (("x", x), ("y", y), ("z", z), ("w", z)) for s, v in enumerate(vals)]
    rows += [row("oracle", s, v - 1, reference=True) for s, v in enumerate(x)]
    [f] = pilot.pilot_figures(rows, target=0.1)
    assert f["order"][:2] == ["x", "y"] and set(f["order"][2:]) == {"z", "w"}
    sds = {(a, b): sd for a, b, _, sd in f["pairs"]}
    assert sds[("x", "y")] == pytest.approx(0.129099, rel=1e-5)
    assert len(f["pairs"]) == 2 and len(f["identical"]) == 1
    sd_median = (0.129099 + 1.154701) / 2
    assert f["sd_median"] == pytest.approx(sd_median, rel=1e-5)
    assert f["seeds_needed"] == math.ceil((1.96 * sd_median / 0.1) ** 2) == 159
    assert f["cpu_per_seed"] == pytest.approx(5 * 2.0)  # every agent's episode, the reference's too


def test_recommended_seeds_fill_the_budget_with_a_common_cap(script):
    pilot = script("pilot_leaderboard")
    figures = [{"seeds_needed": 3, "cpu_per_seed": 10.0}, {"seeds_needed": 500, "cpu_per_seed": 10.0},
               {"seeds_needed": 40, "cpu_per_seed": 20.0}]
    # floor 10 for the first; the others share what is left: cap c with 10*10 + 10*c + 20*min(40, c) <= 1300 -> c = 40
    assert pilot.recommend_seeds(figures, 1300.0) == {0: 10, 1: 40, 2: 40}
    assert pilot.recommend_seeds(figures, 1299.0) == {0: 10, 1: 39, 2: 39}
    assert pilot.recommend_seeds(figures, 10.0) == {0: 10, 1: 10, 2: 10}  # not even the floor fits: the floor
