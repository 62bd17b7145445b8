"""The leaderboard's report: the paired ranking against a hand computation on a tiny grid, ties, references, the
flagged constant column, the derived column missed_above_oracle, failed seeds left out of their pairs."""

import math

import numpy as np
import pytest

from slam_gym.leaderboard import Grid, markdown, summarise
from slam_gym.leaderboard.report import MIN_PAIRED_SEEDS, html_report, paired_difference, plots, rank_block

ENV = "SlamGym/MdaDense-v0"
SEEDS = range(6)
BASE = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]  # agent a's missed_assoc_pct by seed


def _rows(missed: dict, params=None, reference=(), failed=None, **other) -> list[dict]:
    """Records built by hand: agent -> missed_assoc_pct by seed; ``other``: column -> agent -> values by seed (a
    single value: the same on every seed); ``failed``: agent -> seeds whose episode failed."""
    rows = []
    for agent, values in missed.items():
        for s, v in zip(SEEDS, values):
            r = {"env_id": ENV, "env_params": params or {"clutter_density": 0.1}, "agent": agent, "agent_params": {},
                 "seed": s, "error": None, "missed_assoc_pct": v, "pos_rmse": 0.1 * (s + 1), "gospa": 7.0}
            if agent in reference:
                r["reference"] = True
            for col, by_agent in other.items():
                x = by_agent[agent]
                r[col] = x[s] if isinstance(x, list) else x
            if s in (failed or {}).get(agent, ()):
                r = {**r, "error": "RuntimeError: boom", "missed_assoc_pct": float("nan"),
                     "pos_rmse": float("nan"), "gospa": float("nan")}
            rows.append(r)
    return rows


def tiny_grid():
    """a is the best; b differs from a on one seed only (+12), c by +1 on every seed, d by +3 where it has a value
    (seed 5 failed), and the oracle (a reference) is 0.5 below a everywhere."""
    return _rows({"a": BASE, "b": [v + (12.0 if s == 5 else 0.0) for s, v in enumerate(BASE)],
                  "c": [v + 1.0 for v in BASE], "d": [v + 3.0 for v in BASE], "oracle": [v - 0.5 for v in BASE]},
                 reference=("oracle",), failed={"d": [5]})


def _table(md: str) -> dict:
    """agent -> {column: cell} of the first table of a Markdown report."""
    lines = [line for line in md.splitlines() if line.startswith("| ")]
    head = [h.strip() for h in lines[0].strip("| ").split(" | ")]
    return {cells[1]: dict(zip(head, cells)) for cells in
            ([c.strip() for c in line.strip("| ").split(" | ")] for line in lines[1:])}


def test_paired_intervals_equal_the_hand_computation():
    grid = Grid((), {})
    _, summary = summarise(grid, tiny_grid())
    rk = rank_block(summary, "missed_assoc_pct")
    assert rk.best == "a"  # not the oracle, which is lower but a reference
    # c - a = 1 on every seed: every resample's mean is 1
    assert rk.delta["c"] == (pytest.approx(1.0), pytest.approx(1.0), pytest.approx(1.0), 6)
    # b - a = (0, 0, 0, 0, 0, 12): a resample's mean is 2k, k ~ Binomial(6, 1/6) the draws of seed 5.
    # P(k = 0) = 0.335 > 2.5 %, so the low end is 0; P(k >= 3) = 0.062 > 2.5 % > P(k >= 4) = 0.0087, so the high
    # end is 2 * 3 = 6 (of the 1000 resamples, about 62 have k >= 3 and 9 have k >= 4). The mean is 12 / 6 = 2.
    mean, lo, hi, n = rk.delta["b"]
    assert (mean, lo, hi, n) == (pytest.approx(2.0), pytest.approx(0.0), pytest.approx(6.0), 6)
    # d failed on seed 5: paired with a on seeds 0-4 only (d - a = 3 there)
    assert rk.delta["d"] == (pytest.approx(3.0), pytest.approx(3.0), pytest.approx(3.0), 5)
    assert rk.left_out["d"] == [5] and rk.left_out["a"] == []
    # the reference's difference is shown (below the best), it is not ranked
    assert rk.delta["oracle"][:3] == (pytest.approx(-0.5),) * 3
    assert "oracle" not in rk.rank and rk.label["oracle"] == "ref"


def test_ranks_count_the_agents_better_by_an_interval_that_excludes_zero():
    grid = Grid((), {})
    md = markdown(grid, summarise(grid, tiny_grid())[1])
    t = _table(md)
    # a and b: b - a's interval [0, 6] includes 0, so neither is better: a tie at 1. c: a is better ([1, 1]), b is
    # not (b - c = (-1, ..., -1, 11): [-1, 5]), so 2. d: a, b and c are better on the seeds d has, so 4.
    assert {a: t[a]["rank"] for a in t} == {"oracle": "ref", "a": "=1", "b": "=1", "c": "2", "d": "4"}
    assert list(t) == ["oracle", "a", "b", "c", "d"]  # the reference first, then by rank
    assert t["a"]["Δ missed_assoc_pct"] == "best"
    assert t["b"]["Δ missed_assoc_pct"] == "+2 [0, 6]"
    assert t["d"]["Δ missed_assoc_pct"] == "+3 [3, 3] (5 seeds)"
    assert t["oracle"]["Δ missed_assoc_pct"] == "-0.5 [-0.5, -0.5]"
    assert "`d` has no `missed_assoc_pct` on seed 5 (a failed episode, or nothing to score): left out of its " \
           "pairs." in md
    assert "| d | 6 (1 failed) |" in md


def test_a_tie_where_the_paired_differences_change_sign():
    grid = Grid((), {})
    # y - x = (+1, -1, +1, -1, +1, -1): mean 0, an interval around 0
    rows = _rows({"x": BASE, "y": [v + (1.0 if s % 2 == 0 else -1.0) for s, v in enumerate(BASE)]})
    rk = rank_block(summarise(grid, rows)[1], "missed_assoc_pct")
    mean, lo, hi, _ = rk.delta[[a for a in ("x", "y") if a != rk.best][0]]
    assert lo < 0 < hi
    assert rk.label == {"x": "=1", "y": "=1"}


def test_too_few_shared_seeds_separate_no_one():
    grid = Grid((), {})
    n = MIN_PAIRED_SEEDS - 1
    rows = [r for r in _rows({"x": BASE, "y": [v + 5.0 for v in BASE]}) if r["seed"] < n]
    rk = rank_block(summarise(grid, rows)[1], "missed_assoc_pct")
    assert rk.delta["y"] == (pytest.approx(5.0), pytest.approx(5.0), pytest.approx(5.0), n)
    assert rk.label == {"x": "=1", "y": "=1"}


def test_a_column_the_same_for_all_agents_is_flagged_and_not_ranked():
    grid = Grid((), {}, rank_by="gospa")
    md = markdown(grid, summarise(grid, tiny_grid())[1])
    head = [line for line in md.splitlines() if line.startswith("| rank")][0]
    assert "| gospa (same for all agents) |" in head
    assert "| missed_assoc_pct |" in head  # a column that differs is not flagged
    assert "`gospa` is the same for all agents: not ranked." in md
    flagged = [line for line in md.splitlines() if line.startswith("- Same for all agents (flagged, not ranked): ")]
    assert len(flagged) == 1 and "`gospa`" in flagged[0] and "`missed_assoc_pct`" not in flagged[0]
    t = _table(md)
    assert {t[a]["rank"] for a in t} == {"-", "ref"}
    # one agent that differs on one seed is enough to rank the column
    rows = tiny_grid()
    rows[0]["gospa"] = 6.0
    rk = rank_block(summarise(grid, rows)[1], "gospa")
    assert not rk.constant and rk.best == "a"


def test_higher_is_better_columns_rank_the_other_way_and_report_deltas_in_their_units():
    grid = Grid((), {}, rank_by="assoc_tpr")
    tpr = [0.9, 0.91, 0.92, 0.9, 0.91, 0.92]
    rows = _rows({"x": BASE, "y": BASE}, assoc_tpr={"x": tpr, "y": [v + 0.05 for v in tpr]})
    rk = rank_block(summarise(grid, rows)[1], "assoc_tpr")
    assert rk.best == "y"  # the higher
    assert rk.delta["x"][:3] == (pytest.approx(-0.05),) * 3  # x - y, in assoc_tpr's units
    assert rk.label == {"y": "1", "x": "2"}


def test_missed_above_oracle_subtracts_the_oracle_on_the_same_seed():
    grid = Grid((), {})
    long, summary = summarise(grid, tiny_grid())
    above = long[long["metric"] == "missed_above_oracle"].set_index(["agent", "seed"])["value"]
    assert above[("a", 0)] == pytest.approx(0.5) and above[("b", 5)] == pytest.approx(12.5)
    assert above[("oracle", 3)] == 0.0 and math.isnan(above[("d", 5)])
    no_oracle = [r for r in tiny_grid() if r["agent"] != "oracle"]
    long, _ = summarise(grid, no_oracle)
    assert long.loc[long["metric"] == "missed_above_oracle", "value"].isna().all()


def test_more_than_one_ranked_column():
    grid = Grid((), {}, rank_by="missed_assoc_pct", also_rank_by=("pos_rmse",))
    md = markdown(grid, summarise(grid, tiny_grid())[1])
    t = _table(md)
    assert "rank (pos_rmse)" in t["a"] and "Δ pos_rmse" in t["a"]
    # pos_rmse is the same function of the seed for every agent (d's seed 5 failed): the same for all, not ranked
    assert {t[a]["rank (pos_rmse)"] for a in t} == {"-", "ref"}
    assert "`pos_rmse` is the same for all agents: not ranked." in md


def test_old_records_without_the_reference_flag_compete():
    grid = Grid((), {})
    rows = tiny_grid()
    for r in rows:
        r.pop("reference", None)
    rk = rank_block(summarise(grid, rows)[1], "missed_assoc_pct")
    assert rk.best == "oracle" and rk.label["oracle"] == "1"


def test_the_html_page_holds_the_same_ranks_and_no_external_reference(tmp_path):
    import re

    grid = Grid((), {})
    summary = summarise(grid, tiny_grid())[1]
    png = tmp_path / "MdaDense-v0_clutter_density_missed_assoc_pct.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(16))
    page = html_report(grid, summary, [png])
    ranks = re.findall(r'<td class="rank" data-sort="[^"]*">([^<]*)</td>\s*<td data-sort="([^"]*)" data-text', page)
    assert [(a, r) for r, a in ranks] == [("oracle", "ref"), ("a", "=1"), ("b", "=1"), ("c", "2"), ("d", "4")]
    assert "data:image/png;base64," in page
    assert not re.search(r'(src|href)="(?!data:)', page)  # nothing loaded from outside the file
    assert np.isfinite(float(re.findall(r'data-sort="([-0-9.e]+)"', page)[0]))


def test_rank_by_takes_a_list_in_a_grid_file_and_on_the_command_line(tmp_path, monkeypatch):
    from slam_gym.leaderboard import load_grid

    cfg = tmp_path / "grid.toml"
    cfg.write_text('rank_by = ["missed_above_oracle", "pos_rmse", "missed_above_oracle"]\n[[grid]]\n'
                   'env = "SlamGym/MdaCircle-v0"\nagents = ["nn"]\n')
    g = load_grid(config=cfg)
    assert g.rank_by == "missed_above_oracle" and g.ranked == ("missed_above_oracle", "pos_rmse")
    for bad, message in (('rank_by = []', "rank_by must be a column name or a list"),
                         ('rank_by = ["pos_rmse", "speed"]', "unknown metric 'speed'; valid")):
        cfg.write_text(bad + '\n[[grid]]\nenv = "SlamGym/MdaCircle-v0"\nagents = ["nn"]\n')
        with pytest.raises(ValueError, match=message):
            load_grid(config=cfg)
    import slam_gym.leaderboard
    from slam_gym.cli import main

    seen = {}

    def fake_run(grid, *args, **kwargs):
        seen["ranked"] = grid.ranked
        return {"markdown": "# table", "plots": [], "episodes_failed": 0}

    monkeypatch.setattr(slam_gym.leaderboard, "run_leaderboard", fake_run)
    cfg.write_text('[[grid]]\nenv = "SlamGym/MdaCircle-v0"\nagents = ["nn"]\n')
    assert main(["leaderboard", "--config", str(cfg), "--out", str(tmp_path / "o"), "--quiet",
                 "--rank-by", "gospa_observed,wrong_assoc_pct", "--rank-by", "nees"]) == 0
    assert seen["ranked"] == ("gospa_observed", "wrong_assoc_pct", "nees")


def test_a_pooled_parameter_makes_one_table_whose_pairs_are_its_values_and_seeds(tmp_path):
    """Five fixed logs (robots) on one seed each: per robot a table of one seed separates no one; pooled over the
    robot (``pair_over``), the five logs are the pairs, and b - a = +1 on every log separates them."""
    rows = []
    for robot in range(1, 6):
        for agent, shift in (("a", 0.0), ("b", 1.0), ("oracle", -0.5)):
            rows.append({"env_id": "SlamGym/Mrclam-v0", "env_params": {"dataset": 7, "robot": robot}, "agent": agent,
                         "agent_params": {}, "seed": 0, "error": None, "missed_assoc_pct": 10.0 * robot + shift,
                         "reference": agent == "oracle"})
    per_robot = markdown(Grid((), {}), summarise(Grid((), {}), rows)[1])
    assert per_robot.count("## SlamGym/Mrclam-v0") == 5 and "| =1 | b |" in per_robot
    grid = Grid((), {"SlamGym/Mrclam-v0": ["robot"]}, pair_over={"SlamGym/Mrclam-v0": "robot"})
    long, summary = summarise(grid, rows)
    assert set(summary["env_params"]) == {'{"dataset":7}'}  # one table, the robot pooled
    rk = rank_block(summary, "missed_assoc_pct")
    assert rk.delta["b"] == (pytest.approx(1.0), pytest.approx(1.0), pytest.approx(1.0), 5)
    assert rk.label["a"] == "1" and rk.label["b"] == "2"
    # the oracle's floor is taken on the same robot and seed before pooling: 0.5 below a on every log
    above = long[(long["metric"] == "missed_above_oracle") & (long["agent"] == "a")]["value"]
    assert above.tolist() == pytest.approx([0.5] * 5)
    md = markdown(grid, summary)
    assert md.count("## SlamGym/Mrclam-v0") == 1
    assert plots(grid, summary, tmp_path) == []  # the pooled parameter is no axis to plot against
    assert "Pooled over `robot`: the pairs are its values and seeds (robot=1 seed 0, robot=2 seed 0" in md
