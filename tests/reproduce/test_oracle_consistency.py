"""``slam-gym reproduce oracle-consistency``: the page's figures are the means of its own per-episode CSV, and the
NEES band is the chi-square band of the mean of ``runs`` values of 3 dof."""

import pandas as pd
from scipy.stats import chi2

from slam_gym import reproduce


def test_page_holds_the_means_of_its_runs_and_the_chi2_band(tmp_path, data_dir):
    rows = reproduce.run("reproduce", "oracle-consistency", tmp_path, quick=True, circle_runs=3, phd_runs=1, steps=15)
    runs = pd.read_csv(tmp_path / "consistency_runs.csv")
    assert len(rows) == len(runs) == 4 and set(runs.steps) == {15}
    circle = runs[runs.env_id == "SlamGym/MdaCircle-v0"]
    assert sorted(circle.seed) == [0, 1, 2]
    page = (tmp_path / "consistency.md").read_text()
    line = next(x for x in page.splitlines() if x.startswith("| MdaCircle-v0 |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[1:3] == ["3", "15"]
    # the page rounds the means to 3, 4, 2 and 2 decimals
    assert abs(float(cells[3]) - circle.pos_rmse.mean()) <= 5e-4
    assert abs(float(cells[4]) - circle.heading_rmse.mean()) <= 5e-5
    nees, band = cells[5].split(" (")
    assert abs(float(nees) - circle.nees.mean()) <= 5e-3
    lo, hi = (float(v) for v in band.rstrip(")").split(" - "))
    assert abs(lo - chi2.ppf(0.025, 9) / 3) <= 5e-3 and abs(hi - chi2.ppf(0.975, 9) / 3) <= 5e-3
    assert abs(float(cells[6]) - circle.gospa.mean()) <= 5e-3
