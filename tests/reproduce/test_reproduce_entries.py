"""``slam-gym reproduce`` and ``slam-gym bench``: the list, every entry's quick run (its CSV, its stamped Markdown
page and its PNG), and bad arguments refused with an argparse error (exit 2, one line naming the option) before
anything runs or is written."""

import ast
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from slam_gym import reproduce
from slam_gym.reproduce import phd_table3 as t3
from slam_gym.cli import main

PACKAGE = Path(reproduce.__file__).parent
REQUIRED = {"reproduce": {"mda-fig7", "mda-fig9", "mda-fig10", "ip-examples", "phd-table2", "phd-table3",
                          "real-data"},
            "bench": {"env", "agents", "phd", "leaderboard"}}
#: entries whose quick run reads a data set (the PHD world, MRCLAM)
NEEDS_DATA = {("reproduce", "phd-table2"), ("reproduce", "phd-table3"), ("reproduce", "real-data"),
              ("reproduce", "oracle-consistency"), ("bench", "phd"), ("bench", "phd-equivalence")}
ALL = [(kind, name) for kind in reproduce.KINDS for name in reproduce.names(kind)]


def _argparse_error(capsys, call, *fragments):
    with pytest.raises(SystemExit) as exc:
        call()
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert ": error: " in err and "Traceback" not in err
    for f in fragments:
        assert f in err, err
    return err


@pytest.mark.parametrize("kind", reproduce.KINDS)
def test_list_names_every_entry(capsys, kind):
    assert main([kind, "--list"]) == 0
    listed = [line.split()[0] for line in capsys.readouterr().out.splitlines()]
    assert listed == reproduce.names(kind)
    assert REQUIRED[kind] <= set(listed)
    modules = {p.stem for p in PACKAGE.glob("*.py")} - {"__init__", "common", "association"}
    assert len(ALL) == len(modules)  # every module is an entry of one kind


def test_unknown_name_lists_the_valid_ones():
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "mda-fig8"])
    msg = str(exc.value)
    assert "unknown reproduction 'mda-fig8'" in msg and all(n in msg for n in REQUIRED["reproduce"])
    with pytest.raises(SystemExit, match="give a benchmark name, or --list"):
        main(["bench"])


def test_python_api_refuses_unknown_options(tmp_path):
    with pytest.raises(TypeError, match=r"unknown option\(s\) \['run'\]"):
        reproduce.run("reproduce", "ip-examples", tmp_path, quick=True, run=3)
    with pytest.raises(ValueError, match="unknown benchmark 'nope'"):
        reproduce.get("bench", "nope")


def test_the_harness_imports_no_agents_and_no_baselines():
    """Agents are reached by name through slam_gym.registry only, anywhere in the package."""
    for path in PACKAGE.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                mods = [node.module or ""]
            else:
                continue
            assert not any(m.split(".")[0] in ("agents", "baselines") for m in mods), (path.name, mods)


@pytest.mark.parametrize("kind, name", ALL, ids=[f"{k}-{n}" for k, n in ALL])
def test_quick_run_writes_csv_markdown_and_png(request, tmp_path, kind, name):
    if (kind, name) in NEEDS_DATA:
        request.getfixturevalue("data_dir")
    if name == "kernels":
        pytest.importorskip("numba")
    out = tmp_path / "out"
    argv = [kind, name, "--quick", "--out", str(out)]
    if name == "phd-equivalence":
        argv += ["--record", str(tmp_path / "ref.npz")]
    assert main(argv) == 0
    assert list(out.glob("*.csv")), "no CSV"
    pages = list(out.glob("*.md"))
    assert len(pages) == 1
    lines = pages[0].read_text().splitlines()
    assert lines[0] == f"Command: `slam-gym {kind} {name} --quick --out {out}" + (
        f" --record {tmp_path / 'ref.npz'}`  " if name == "phd-equivalence" else "`  ")
    assert lines[1].startswith("Commit: ") and lines[2].startswith("Date: ") and lines[3].startswith("Versions: ")
    assert lines[4].startswith("Machine: ")
    assert lines[6].startswith("# ")  # the page itself, after a blank line
    assert bool(list(out.glob("*.png"))) == reproduce.get(kind, name).has_plot


# ---- what the old scripts' tests checked -----------------------------------------------------------------------


@pytest.mark.parametrize("argv, fragment", [
    (["--runs", "0"], "--runs"),
    (["--steps", "0"], "--steps"),
    (["--densities", "abc"], "--densities"),
    (["--densities", "0.01,-1"], "--densities"),
    (["--agents", "nn,foo"], "unknown agent(s) ['foo']"),
])
def test_mda_fig7_bad_arguments_write_nothing(capsys, tmp_path, argv, fragment):
    out = tmp_path / "f7"
    _argparse_error(capsys, lambda: main(["reproduce", "mda-fig7", "--out", str(out), "--runs", "1", "--steps", "5",
                                          "--densities", "0.01", *argv]), fragment)
    assert not out.exists()


def test_mda_fig7_paired_differences():
    """The paired table takes a - b over the seeds both agents ran, in the paper's order (MDA < JCBB < NN), and
    says 'below' only when a is under b by more than two standard errors."""
    from slam_gym.reproduce.mda_fig7 import paired_differences

    missed = {"nn": [2.0, 2.2, 2.1, 1.9], "jcbb": [1.5, 1.9, 1.5, 1.7], "mda": [1.6, 1.8, 1.6, 1.8]}
    rows = [dict(param=0.03, label=a, seed=s, missed_assoc_pct=v) for a, vs in missed.items()
            for s, v in enumerate(vs)]
    rows.append(dict(param=0.03, label="nn", seed=9, missed_assoc_pct=50.0))  # no partner: must not count
    out = paired_differences(pd.DataFrame(rows), ["nn", "jcbb", "mda"])
    assert [(r.a, r.b) for r in out.itertuples()] == [("mda", "jcbb"), ("mda", "nn"), ("jcbb", "nn")]
    for r in out.itertuples():
        d = np.subtract(missed[r.a], missed[r.b])
        assert r.seeds == 4
        assert r.a_minus_b_mean == pytest.approx(d.mean())
        assert r.a_minus_b_se == pytest.approx(d.std(ddof=1) / 2.0)
    below = {(r.a, r.b): r.below for r in out.itertuples()}
    # jcbb - nn = -0.40 (se 0.091) and mda - nn = -0.35 (se 0.087): below; mda - jcbb = +0.05: not below
    assert below == {("mda", "jcbb"): False, ("mda", "nn"): True, ("jcbb", "nn"): True}
    assert paired_differences(pd.DataFrame(rows[:1]), ["nn"]).empty


@pytest.mark.parametrize("seeds", ["5:2", "abc", "1:2:3"])
def test_agent_comparison_bad_seeds(capsys, tmp_path, seeds):
    out = tmp_path / "cmp"
    _argparse_error(capsys, lambda: main(["reproduce", "agent-comparison", "--env", "SlamGym/MdaCircle-v0",
                                          "--agents", "nn", "--seeds", seeds, "--env-kwarg", "episode_steps=3",
                                          "--out", str(out)]), "--seeds")
    assert not out.exists()


def test_bench_agents_bad_seeds(capsys):
    _argparse_error(capsys, lambda: main(["bench", "agents", "--env", "SlamGym/MdaCircle-v0", "--agents", "nn",
                                          "--seeds", "3:3", "--env-kwarg", "episode_steps=3"]), "--seeds",
                    "0 <= A < B")


def test_agent_comparison_keeps_rows_of_the_same_comparison_only(capsys, tmp_path):
    out = tmp_path / "cmp"
    csv = out / "comparison.csv"

    def run(*agents_and_extra, env="SlamGym/MdaCircle-v0", seeds="0:2"):
        return main(["reproduce", "agent-comparison", "--env", env, "--seeds", seeds, "--env-kwarg",
                     "episode_steps=3", *agents_and_extra[1:], "--out", str(out), "--agents",
                     *agents_and_extra[0].split()])

    assert run("nn") == 0
    first = csv.read_bytes()
    # another env, other seeds, other env parameters: refused before anything runs, the file untouched
    _argparse_error(capsys, lambda: run("jcbb", env="SlamGym/MdaDense-v0"), "--out", "another comparison",
                    "SlamGym/MdaDense-v0", "use another --out")
    _argparse_error(capsys, lambda: run("jcbb", seeds="5:8"), "another comparison", "seeds")
    _argparse_error(capsys, lambda: run("jcbb", "--env-kwarg", "clutter_density=0.02"), "another comparison",
                    "env parameters")
    assert csv.read_bytes() == first
    # the same comparison: the other agent's rows are kept, as before
    assert run("jcbb") == 0
    rows = pd.read_csv(csv)
    assert sorted(set(zip(rows.agent, rows.seed))) == [("jcbb", 0), ("jcbb", 1), ("nn", 0), ("nn", 1)]
    assert set(rows.env_id) == {"SlamGym/MdaCircle-v0"}
    summary = pd.read_csv(out / "comparison_summary.csv")
    assert sorted(summary.agent) == ["jcbb", "nn"] and list(summary.episodes) == [2, 2]
    # rerunning every agent of the file on another env keeps nothing old, so nothing mixes: allowed, as before
    assert run("nn jcbb", env="SlamGym/MdaDense-v0") == 0
    assert set(pd.read_csv(csv).env_id) == {"SlamGym/MdaDense-v0"}


def test_agent_comparison_pairs_the_agents_and_profiles_what_they_defer(tmp_path):
    """The paired table is computed from the per-episode rows, and the deferral profile counts mda's deferrals
    (it defers at its own frame every measurement of its window) but has no row for nn (which never defers)."""
    out = tmp_path / "cmp"
    assert main(["reproduce", "agent-comparison", "--env", "SlamGym/MdaCircle-v0", "--seeds", "0:3", "--env-kwarg",
                 "episode_steps=6", "--env-kwarg", "clutter_density=0.02", "--agents", "nn", "mda",
                 "--deferral-profile", "1", "--out", str(out)]) == 0
    rows = pd.read_csv(out / "comparison.csv")
    paired = pd.read_csv(out / "comparison_paired.csv")
    assert list(zip(paired.a, paired.b)) == [("nn", "mda")]
    t = rows.pivot(index="seed", columns="agent", values="missed_assoc_pct")
    diff = (t["nn"] - t["mda"]).to_numpy()
    assert paired.seeds[0] == 3
    np.testing.assert_allclose(paired.a_minus_b_mean[0], diff.mean(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(paired.a_minus_b_se[0], diff.std(ddof=1) / np.sqrt(3), rtol=1e-12, atol=1e-12)
    assert paired.a_wins[0] == np.count_nonzero(diff < 0) and paired.b_wins[0] == np.count_nonzero(diff > 0)
    summary = pd.read_csv(out / "comparison_summary.csv").set_index("agent")
    assert summary.loc["nn", "deferrals_per_episode"] == 0 and summary.loc["mda", "deferrals_per_episode"] > 0
    prof = pd.read_csv(out / "comparison_deferrals.csv")
    assert list(prof.agent) == ["mda"] and prof.seeds[0] == 1
    r = prof.iloc[0]
    assert 0 < r.deferred <= r.decisions
    assert r.deferred == sum(r[c] for c in prof.columns if c.startswith("truth_"))
    assert r.deferred == sum(r[c] for c in prof.columns if c.startswith("kind_"))
    # the profile's deferrals are the deferrals of the comparison's episode of the first seed
    assert r.deferred == rows[(rows.agent == "mda") & (rows.seed == 0)].n_deferred.item()
    page = (out / "comparison.md").read_text()
    assert "Paired differences" in page and "What each agent defers" in page


def test_agent_comparison_refuses_a_negative_deferral_profile(capsys, tmp_path):
    _argparse_error(capsys, lambda: main(["reproduce", "agent-comparison", "--quick", "--deferral-profile", "-1",
                                          "--out", str(tmp_path / "c")]), "--deferral-profile", "at least 0")


def test_agent_comparison_out_that_is_not_a_csv(capsys, tmp_path):
    out = tmp_path / "cmp"
    out.mkdir()
    (out / "comparison.csv").write_text("")
    _argparse_error(capsys, lambda: main(["reproduce", "agent-comparison", "--env", "SlamGym/MdaCircle-v0",
                                          "--agents", "nn", "--seeds", "0:1", "--out", str(out)]),
                    "--out", "not a comparison CSV")
    assert (out / "comparison.csv").read_text() == ""


def test_real_data_robot_out_of_range(capsys, tmp_path):
    out = tmp_path / "rd"
    _argparse_error(capsys, lambda: main(["reproduce", "real-data", "mrclam", "--robots", "9", "--agents", "nn",
                                          "--out", str(out)]), "--robots", "9")
    _argparse_error(capsys, lambda: main(["reproduce", "real-data", "mrclam12", "--out", str(out)]), "mrclam12")
    _argparse_error(capsys, lambda: main(["reproduce", "real-data", "../kitti", "--out", str(out)]), "../kitti")
    # a name that could be a registered log's is looked up in the data directory's manifest, and refused there
    with pytest.raises(SystemExit, match=r"no data set or registered log \['kitti'\]"):
        main(["reproduce", "real-data", "kitti", "--out", str(out)])
    assert not out.exists()


def test_real_data_runs_the_phd_family_with_its_settings_for_the_data(data_dir, tmp_path):
    """phd3 on MRCLAM gets settings="mrclam" (the row says so), nn gets none; the same settings as the real preset's
    grid gives the PHD family there."""
    import csv

    from slam_gym.leaderboard import load_grid

    out = tmp_path / "rd"
    assert main(["reproduce", "real-data", "mrclam", "--robots", "1", "--agents", "phd3", "nn", "--episode-steps",
                 "5", "--out", str(out)]) == 0
    rows = {r["agent"]: r for r in csv.DictReader((out / "results.csv").open())}
    assert rows["phd3"]["agent_settings"] == "settings=mrclam" and rows["nn"]["agent_settings"] == ""
    assert not rows["phd3"]["error"] and float(rows["phd3"]["pos_rmse"]) >= 0
    by = {(t.env_id, t.agent): t.agent_kwargs for t in load_grid(preset="real").tasks}
    assert by[("SlamGym/Mrclam-v0", "phd3")] == {"settings": "mrclam"}
    assert by[("SlamGym/VictoriaPark-v0", "oracle-rbpf")] == {"settings": "victoria-park"}
    assert by[("SlamGym/VictoriaPark-v0", "jcbb")] == {"max_nodes": 2000}


@pytest.mark.parametrize("argv, fragment", [(["--episodes", "0"], "--episodes"), (["--steps", "1"], "--steps"),
                                            (["--agents", "nn", "nope"], "nope")])
def test_bench_kernels_bad_arguments(capsys, argv, fragment):
    _argparse_error(capsys, lambda: main(["bench", "kernels", *argv]), fragment)


def test_bench_kernels_counts_identical_episodes(tmp_path):
    pytest.importorskip("numba")
    assert main(["bench", "kernels", "--episodes", "1", "--steps", "6", "--agents", "nn", "oracle", "--out",
                 str(tmp_path)]) == 0
    rows = pd.read_csv(tmp_path / "kernel_agreement.csv")
    assert [(r.env, r.agent, r.identical, r.episodes) for r in rows.itertuples()] == [
        (env, a, 1, 1) for env in ("MdaCircle", "MdaDense", "MdaDynamic") for a in ("nn", "oracle")]
    assert (rows.max_dx < 1e-9).all()  # the oracle gets truth by uses_truth, not by its name


@pytest.mark.parametrize("argv, fragment", [(["--episodes", "0"], "--episodes"), (["--kernels", "cuda"], "--kernels")])
def test_bench_env_bad_arguments(capsys, argv, fragment):
    _argparse_error(capsys, lambda: main(["bench", "env", *argv]), fragment)


def test_phd_equivalence_needs_a_mode_and_compares_a_recording_to_zero(capsys, tmp_path, data_dir):
    _argparse_error(capsys, lambda: main(["bench", "phd-equivalence", "--out", str(tmp_path)]), "--record", "--compare")
    _argparse_error(capsys, lambda: main(["bench", "phd-equivalence", "--compare", str(tmp_path / "none.npz")]),
                    "no recording")
    ref = tmp_path / "ref.npz"
    reproduce.run("bench", "phd-equivalence", tmp_path / "a", quick=True, record=ref)
    same = reproduce.run("bench", "phd-equivalence", tmp_path / "b", quick=True, compare=ref)
    assert same == {"max_abs_diff": 0.0, "max_rel_diff": 0.0, "discrete_identical": True}


@pytest.mark.parametrize("argv, fragment", [(["--plan", "phd3:1:maybe"], "--plan"), (["--plan", "phd9:1:on"], "phd9"),
                                            (["--filters", "phd3,nope"], "nope")])
def test_phd_table2_bad_arguments_write_nothing(capsys, tmp_path, argv, fragment):
    out = tmp_path / "phd"
    _argparse_error(capsys, lambda: main(["reproduce", "phd-table2", "--out", str(out), *argv]), fragment)
    assert not out.exists()


@pytest.mark.parametrize("argv, fragment", [(["--rows", "phd3"], "--rows"), (["--rows", "phd9:1"], "phd9"),
                                            (["--rows", "phd3:0"], "--rows"), (["--seeds", "5:2"], "--seeds")])
def test_phd_table3_bad_arguments_write_nothing(capsys, tmp_path, argv, fragment):
    out = tmp_path / "t3"
    _argparse_error(capsys, lambda: main(["reproduce", "phd-table3", "--out", str(out), *argv]), fragment)
    assert not out.exists()
    _argparse_error(capsys, lambda: main(["reproduce", "phd-table3", "--out", str(out), "--merge",
                                          str(tmp_path / "none")]), "--merge", "no runs.csv")


def test_phd_table3_resumes_and_merges(tmp_path, data_dir):
    """Seeds run in two folders merge into one table without repeating a run; a rerun runs nothing new; the pooled
    RMSE is the root of the mean of the runs' mean squared errors."""
    a = reproduce.run("reproduce", "phd-table3", tmp_path / "a", quick=True, rows=[("phd1", 1)], seeds=[1], steps=12)
    b = reproduce.run("reproduce", "phd-table3", tmp_path / "b", quick=True, rows=[("phd1", 1)], seeds=[1, 2],
                      steps=12, merge=[tmp_path / "a"])
    assert len(a["rows"]) == 1 and len(b["rows"]) == 2  # seed 1 came from a, seed 2 was run
    (s,) = b["summary"]
    assert (s["runs"], s["seeds"], s["steps"]) == (2, "1-2", 12)
    runs = pd.read_csv(tmp_path / "b" / "runs.csv")
    assert sorted(runs.seed) == [1, 2] and (runs.steps == 12).all()
    assert s["pos_rmse"] == pytest.approx(np.sqrt(np.mean(runs.pos_rmse**2)), rel=1e-9)
    again = reproduce.run("reproduce", "phd-table3", tmp_path / "b", quick=True, rows=[("phd1", 1)], seeds=[1, 2],
                          steps=12, merge=[tmp_path / "a"])
    assert len(again["rows"]) == 2 and len(pd.read_csv(tmp_path / "b" / "runs.csv")) == 2
    page = (tmp_path / "b" / "table3.md").read_text()
    assert "| phd1 | 1 | 2 (1-2) | 12 (" in page and "(154.49)" in page and "Not run yet" not in page


def test_phd_table3_upgrades_an_old_runs_csv_and_says_what_is_missing(tmp_path, data_dir):
    """A runs.csv without the commit column (an earlier version's) is read, and rewritten with it before new runs are
    appended; each new run records its commit; the page lists the seeds each row still lacks, priced at the row's
    CPU seconds a run, and the commits the runs were made at."""
    out = tmp_path / "t3"
    reproduce.run("reproduce", "phd-table3", out, quick=True, rows=[("phd1", 1)], seeds=[1], steps=12)
    old = pd.read_csv(out / "runs.csv").drop(columns="commit")
    old.to_csv(out / "runs.csv", index=False)
    r = reproduce.run("reproduce", "phd-table3", out, quick=True, rows=[("phd1", 1)], seeds=[1, 2, 4], steps=12)
    runs = pd.read_csv(out / "runs.csv", keep_default_na=False)
    assert list(runs.columns) == t3.RUN_FIELDS and sorted(runs.seed) == [1, 2, 4]
    assert runs.set_index("seed").commit[1] == "" and runs.set_index("seed").commit[2] != ""
    (s,) = r["summary"]
    assert s["cpu_s_per_run"] == pytest.approx(runs.cpu_s.mean(), rel=1e-12)
    page = (out / "table3.md").read_text()
    assert "Every row holds its 3 runs (seeds 1-2 4)." in page
    assert "not recorded (1 run)" in page and f"{runs.commit[runs.seed == 2].item()} (2 runs)" in page
    assert "| p_detect_model | constant | linear |" in page  # the preset's settings, read from the agent
    reproduce.run("reproduce", "phd-table3", out, quick=True, rows=[("phd1", 1), ("phd1", 3)], seeds=[1, 2, 3, 4],
                  steps=12, summarise_only=True)
    page = (out / "table3.md").read_text()
    hours = 1 * runs.cpu_s.mean() / 3600
    assert f"- phd1 N = 1: 1 run of 12 steps (seeds 3), about {hours:.1f} CPU hours" in page
    assert "- phd1 N = 3: 4 runs of 12 steps (seeds 1-4), unpriced" in page and "besides phd1 N = 3" in page
    # an earlier version's runs.csv that holds only its header (stopped before its first run) is upgraded too
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "runs.csv").write_text(",".join(k for k in t3.RUN_FIELDS if k != "commit") + "\n")
    reproduce.run("reproduce", "phd-table3", empty, quick=True, rows=[("phd1", 1)], seeds=[1], steps=12)
    runs = pd.read_csv(empty / "runs.csv", keep_default_na=False)
    assert list(runs.columns) == t3.RUN_FIELDS and runs.commit[0] != ""


def test_phd_table3_still_missing_prices_each_row_at_the_page_run_length():
    """Made-up runs: the price is the row's own CPU seconds a run at the page's length (a run of another length is
    neither counted nor priced), a row without runs is priced between its neighbours in N, and the seeds are listed
    in order whatever order --seeds gave."""
    def run(f, n, seed, steps, cpu_s):
        return {"filter": f, "particles": n, "seed": seed, "steps": steps, "scored": 10, "pos_ms": 1.0,
                "pos_rmse": 1.0, "resampled_pct": 0.0, "ess_pct": 1.0, "n_components": 1.0, "map_size": 1.0,
                "cpu_ms_per_step": 1.0, "ms_per_step": 1.0, "wall_s": cpu_s, "cpu_s": cpu_s, "commit": "abc"}

    rows = [run("phd3", 1, s, 7228, 3600.0) for s in (1, 2)] + [run("phd3", 10, 1, 7228, 36000.0)]
    rows += [run("phd3", 1, s, 30, 1.0) for s in (3, 4, 5)]  # short runs: the most common length of phd3 N = 1
    summ = [t3.summarise(rows, "phd3", 1), t3.summarise(rows, "phd3", 10)]
    assert summ[0]["steps"] == 30  # so N = 1 has no summary at the page's length and is priced from its neighbours
    lines = t3._still_missing(rows, [("phd3", 1), ("phd3", 10), ("phd3", 5)], [5, 3, 1, 2, 4], summ, 7228)
    text = "\n".join(lines)
    assert "- phd3 N = 1: 3 runs of 7228 steps (seeds 3-5), unpriced" in text
    assert "- phd3 N = 10: 4 runs of 7228 steps (seeds 2-5), about 40.0 CPU hours at 36000 s a run" in text
    assert "- phd3 N = 5: 5 runs of 7228 steps (seeds 1-5), unpriced" in text  # no N = 1 price at this length
    full = [run("phd3", 1, s, 7228, 3600.0) for s in (1, 2)] + [run("phd3", 10, 1, 7228, 36000.0)]
    summ = [t3.summarise(full, "phd3", 1), t3.summarise(full, "phd3", 10)]
    text = "\n".join(t3._still_missing(full, [("phd3", 5)], [1, 2], summ, 7228))
    assert "- phd3 N = 5: 2 runs of 7228 steps (seeds 1-2), about 10.0 CPU hours at 18000 s a run" in text


def test_phd_table3_prices_a_row_without_runs_between_its_neighbours():
    summ = [{"filter": "phd3", "particles": 1, "steps": 7, "cpu_s_per_run": 50.0},
            {"filter": "phd3", "particles": 10, "steps": 7, "cpu_s_per_run": 185.0},
            {"filter": "phd2b", "particles": 1, "steps": 7, "cpu_s_per_run": 40.0}]
    assert t3.cpu_price(summ, "phd3", 5, 7) == pytest.approx(50.0 + 135.0 * 4 / 9)
    assert t3.cpu_price(summ, "phd3", 10, 7) == 185.0
    assert t3.cpu_price(summ, "phd2b", 5, 7) is None and t3.cpu_price(summ, "phd1", 1, 7) is None
    assert t3.cpu_price(summ, "phd3", 10, 8) is None  # a summary of runs of another length is no price
    rows = [{"filter": "phd3", "particles": 1, "seed": s, "steps": 7} for s in (1, 2, 5)]
    assert t3.missing_runs(rows, [("phd3", 1), ("phd3", 5)], range(1, 7), 7) == {("phd3", 1): [3, 4, 6],
                                                                                  ("phd3", 5): [1, 2, 3, 4, 5, 6]}
    assert t3.missing_runs(rows, [("phd3", 1)], [1, 2], 8) == {("phd3", 1): [1, 2]}  # another length is not a run


# ---- the figures themselves ------------------------------------------------------------------------------------


def test_ip_examples_give_the_papers_bounds(tmp_path):
    """The quick run's Monte Carlo P(CA) is near the paper's, and the bounds do not depend on the samples."""
    result = reproduce.run("reproduce", "ip-examples", tmp_path, quick=True)
    two, three = result["rows"]
    assert two["mc_ip"] == pytest.approx(0.87, abs=0.01) and three["mc_ip"] == pytest.approx(0.882, abs=0.01)
    assert two["same_choices"] and three["same_choices"]
    assert two["ip_bound_eq17"] == pytest.approx(0.870, abs=1e-3) and two["nis_bound"] == pytest.approx(0.263, abs=1e-3)
    assert three["ip_bound_eq17"] == pytest.approx(0.874, abs=1e-3) and three["nis_bound"] == pytest.approx(0.345,
                                                                                                         abs=1e-3)
    page = (tmp_path / "ip_examples.md").read_text()
    assert page.startswith(f"Command: `python: slam_gym.reproduce.run('reproduce', 'ip-examples', '{tmp_path}', "
                           "quick=True)`")
    assert re.search(r"\| two landmarks \| \d\d\.\d % \| 87\.0 % \| 26\.3 % \| 87 / 86\.9 / 26 \|", page)


def test_mda_fig9_reports_the_decided_pose_error(tmp_path):
    """x_err_decided differs from x_err for mda (which decides a frame one frame later) and not for nn."""
    result = reproduce.run("reproduce", "mda-fig9", tmp_path, quick=True, agents=["nn", "mda"], densities=[0.01],
                           runs=1, steps=20)
    t = result["time"]
    nn, mda = (t[t.agent == a] for a in ("nn", "mda"))
    np.testing.assert_array_equal(nn.x_rms, nn.x_rms_decided)
    assert (mda.x_rms != mda.x_rms_decided).any()
