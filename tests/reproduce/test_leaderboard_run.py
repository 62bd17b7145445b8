"""``slam-gym bench leaderboard-run``: a timed run's page holds its figures and the run's tables, a folder with a
results file is refused (a resumed run would time only its rest), and a --quick run writes no docs page."""

import csv

import pytest

from slam_gym import reproduce


def test_the_page_holds_the_timing_and_the_run_tables_and_a_second_run_into_the_same_folder_is_refused(tmp_path):
    out = tmp_path / "run"
    result = reproduce.run("bench", "leaderboard-run", out, quick=True)
    (row,) = csv.DictReader((out / "leaderboard_run.csv").open())
    assert int(row["episodes"]) == 2 and int(row["failed"]) == 0 and row["workers"] == "1"
    assert float(row["wall_s"]) >= float(row["episodes_s"]) > 0 and float(row["episodes_cpu_s"]) > 0
    page = (out / "leaderboard_run.md").read_text()
    assert "# The quick leaderboard, timed" in page and "**Wall time: " in page
    # the run's own tables, unchanged, below the figures
    tables = (out / "leaderboard" / "leaderboard.md").read_text().split("\n", 1)[1].strip()
    assert tables in page and result["markdown"].split("\n", 1)[1].strip() == tables
    with pytest.raises(ValueError, match="exists: a resumed run would time only the episodes left"):
        reproduce.run("bench", "leaderboard-run", out, quick=True)


def test_a_quick_run_writes_no_docs_page_and_a_bad_preset_or_budget_is_refused(tmp_path):
    with pytest.raises(ValueError, match="--docs: a --quick run"):
        reproduce.run("bench", "leaderboard-run", tmp_path / "a", quick=True, docs=tmp_path / "page.md")
    with pytest.raises(ValueError, match=r"--preset: unknown preset 'fast'"):
        reproduce.run("bench", "leaderboard-run", tmp_path / "b", quick=True, preset="fast")
    with pytest.raises(ValueError, match="--budget-min must be > 0"):
        reproduce.run("bench", "leaderboard-run", tmp_path / "c", quick=True, budget_min=0.0)
    assert not (tmp_path / "page.md").exists() and not list(tmp_path.iterdir())
