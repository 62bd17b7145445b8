"""``slam-gym bench leaderboard-pilot``: the paired standard deviations and seed counts it derives, against hand
computations, and its page section written between the markers of a docs page."""

import math

import pytest

from slam_gym.reproduce.leaderboard_pilot import BEGIN, END, pilot_figures, recommend_seeds, write_section


def test_pilot_figures_give_the_seeds_from_the_paired_standard_deviation():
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
    [f] = pilot_figures(rows, target=0.1)
    assert f["order"][:2] == ["x", "y"] and set(f["order"][2:]) == {"z", "w"}
    sds = {(a, b): sd for a, b, _, sd in f["pairs"]}
    assert sds[("x", "y")] == pytest.approx(0.129099, rel=1e-5)
    assert len(f["pairs"]) == 2 and len(f["identical"]) == 1
    sd_median = (0.129099 + 1.154701) / 2
    assert f["sd_median"] == pytest.approx(sd_median, rel=1e-5)
    assert f["seeds_needed"] == math.ceil((1.96 * sd_median / 0.1) ** 2) == 159
    assert f["cpu_per_seed"] == pytest.approx(5 * 2.0)  # every agent's episode, the reference's too


def test_recommended_seeds_fill_the_budget_with_a_common_cap():
    figures = [{"seeds_needed": 3, "cpu_per_seed": 10.0}, {"seeds_needed": 500, "cpu_per_seed": 10.0},
               {"seeds_needed": 40, "cpu_per_seed": 20.0}]
    # floor 10 for the first; the others share what is left: cap c with 10*10 + 10*c + 20*min(40, c) <= 1300 -> c = 40
    assert recommend_seeds(figures, 1300.0) == {0: 10, 1: 40, 2: 40}
    assert recommend_seeds(figures, 1299.0) == {0: 10, 1: 39, 2: 39}
    assert recommend_seeds(figures, 10.0) == {0: 10, 1: 10, 2: 10}  # not even the floor fits: the floor


def test_the_section_replaces_the_one_between_the_markers_and_keeps_the_rest(tmp_path):
    page = tmp_path / "page.md"
    old_begin = "<!-- pilot: begin (written by an older command) -->"
    page.write_text(f"# Title\n\nbefore\n\n{old_begin}\nold figures\n{END}\n\nafter\n")
    write_section(page, f"{BEGIN}\nnew figures\n{END}")
    text = page.read_text()
    assert "old figures" not in text and "new figures" in text
    assert text.startswith("# Title\n\nbefore\n\n") and text.endswith(f"{END}\n\nafter\n")
    assert text.count(END) == 1
    fresh = tmp_path / "fresh.md"
    write_section(fresh, f"{BEGIN}\nfigures\n{END}")  # no page yet: the section alone
    assert fresh.read_text() == f"{BEGIN}\nfigures\n{END}\n"


def test_a_quick_pilot_may_not_write_a_docs_page(tmp_path):
    from slam_gym.reproduce.leaderboard_pilot import check

    options = dict(preset="standard", seeds=4, workers=2, target=0.1, budget_min=30.0)
    check(tmp_path, False, docs=tmp_path / "page.md", **options)  # a full pilot may
    with pytest.raises(ValueError, match="--docs"):
        check(tmp_path, True, docs=tmp_path / "page.md", **options)
    with pytest.raises(ValueError, match="--seeds"):
        check(tmp_path, False, docs=None, **{**options, "seeds": 1})
