"""The HTML report in a real headless browser: the system Chromium driven by selenium through the system chromedriver
(nothing is downloaded). It loads without console errors, a click on a column header sorts the rows, its ranks are
the Markdown's, and it takes a screenshot. Skipped where Chromium is missing, except under CI (``CI=true``), where
``.ci/run`` installs it and a missing browser fails the run."""

import os
import shutil
from pathlib import Path

import pytest

from slam_gym.leaderboard import Grid, write_tables

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"


def _missing() -> str | None:
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (pip install 'slam-gym[test]')"
    for path in (CHROMIUM, CHROMEDRIVER):
        if not (Path(path).exists() or shutil.which(Path(path).name)):
            return f"{path} is missing (apt-get install chromium chromium-driver)"
    return None


@pytest.fixture(scope="module")
def browser():
    why = _missing()
    if why:
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI=true and the browser test cannot run: {why}")
        pytest.skip(why)
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM if Path(CHROMIUM).exists() else shutil.which("chromium")
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--window-size=1500,1100"):
        opts.add_argument(arg)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver_path = CHROMEDRIVER if Path(CHROMEDRIVER).exists() else shutil.which("chromedriver")
    driver = webdriver.Chrome(service=Service(driver_path), options=opts)
    try:
        yield driver
    finally:
        driver.quit()


def _errors(driver) -> list:
    return [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]


MS = {"oracle": 10.0, "a": 0.2, "b": 0.5, "c": 0.3, "d": 0.4}  # ms_per_step: 10 sorts after 0.5 as a number


def _rows(sweep_value: float, shift: float) -> list[dict]:
    """Hand-made records of one block: five agents, six seeds; ``shift`` moves agent c."""
    base = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    agents = {"oracle": [v - 0.5 for v in base], "a": base, "b": [v + (12.0 if s == 5 else 0.0) for s, v in
                                                                  enumerate(base)],
              "c": [v + shift for v in base], "d": [v + 3.0 for v in base]}
    rows = []
    for agent, values in agents.items():
        for s, v in enumerate(values):
            rows.append({"env_id": "SlamGym/MdaDense-v0", "env_params": {"clutter_density": sweep_value},
                         "agent": agent, "agent_params": {}, "seed": s, "error": None, "reference": agent == "oracle",
                         "missed_assoc_pct": v, "pos_rmse": 0.1 * (s + 1) + 0.01 * len(agent), "gospa": 7.0,
                         "assoc_tpr": 1 - v / 100, "ms_per_step": MS[agent] + 0.01 * s})
    return rows


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("board")
    grid = Grid((), {"SlamGym/MdaDense-v0": ["clutter_density"]})
    result = write_tables(grid, _rows(0.05, 1.0) + _rows(0.1, 4.0), out)
    assert result["plots"]
    return out


def _page_ranks(driver) -> list[dict]:
    """Per section: agent -> rank, read from the page."""
    from selenium.webdriver.common.by import By

    out = []
    for table in driver.find_elements(By.CSS_SELECTOR, "table.board"):
        ranks = {}
        for tr in table.find_elements(By.CSS_SELECTOR, "tbody tr"):
            cells = tr.find_elements(By.TAG_NAME, "td")
            ranks[cells[1].text] = cells[0].text
        out.append(ranks)
    return out


def _markdown_ranks(md: str) -> list[dict]:
    out = []
    for section in md.split("\n## ")[1:]:
        lines = [line for line in section.splitlines() if line.startswith("| ") and not line.startswith("| rank")]
        out.append({c[1].strip(): c[0].strip() for c in (line.strip("| ").split(" | ") for line in lines)})
    return out


def _column(driver, table, j: int) -> list[str]:
    from selenium.webdriver.common.by import By

    return [tr.find_elements(By.TAG_NAME, "td")[j].text for tr in table.find_elements(By.CSS_SELECTOR, "tbody tr")]


def test_the_page_loads_without_console_errors_and_matches_the_markdown(browser, report, tmp_path):
    from selenium.webdriver.common.by import By

    browser.get((report / "leaderboard.html").as_uri())
    assert browser.title == "slam-gym leaderboard"
    assert _errors(browser) == []
    sections = browser.find_elements(By.CSS_SELECTOR, "section.block")
    assert [s.find_element(By.TAG_NAME, "h2").text for s in sections] == [
        "SlamGym/MdaDense-v0 · clutter_density=0.05", "SlamGym/MdaDense-v0 · clutter_density=0.1"]
    page = _page_ranks(browser)
    assert page == _markdown_ranks((report / "leaderboard.md").read_text())
    # b - a = (0, ..., 0, 12) has the interval [0, 6]: a tie; c and d differ from a by a constant, and from b by an
    # interval that includes 0
    assert page[0] == {"oracle": "ref", "a": "=1", "b": "=1", "c": "2", "d": "3"}
    assert page[1] == {"oracle": "ref", "a": "=1", "b": "=1", "d": "2", "c": "3"}  # c moved up by 3 points
    # the plots are in the page, as data, and they were decoded (a broken image has no natural width)
    imgs = browser.find_elements(By.CSS_SELECTOR, "img.plot")
    assert imgs and all(i.get_attribute("src").startswith("data:image/png;base64,") for i in imgs)
    assert all(browser.execute_script("return arguments[0].naturalWidth", i) > 100 for i in imgs)
    shot = tmp_path / "leaderboard.png"
    assert browser.save_screenshot(str(shot))
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 20_000


def test_clicking_a_column_header_sorts_the_rows(browser, report):
    from selenium.webdriver.common.by import By

    browser.get((report / "leaderboard.html").as_uri())
    table = browser.find_elements(By.CSS_SELECTOR, "table.board")[0]
    head = [th.text for th in table.find_elements(By.CSS_SELECTOR, "thead th")]
    j = head.index("ms_per_step")
    before = _column(browser, table, 1)
    table.find_elements(By.CSS_SELECTOR, "thead th")[j].click()
    means = [float(x.split(" [")[0]) for x in _column(browser, table, j)]
    assert means == sorted(means)  # numerically, by the mean: 0.525 (b) before 10.025 (oracle)
    after = _column(browser, table, 1)
    assert after == ["a", "c", "d", "b", "oracle"] and before == ["oracle", "a", "b", "c", "d"]
    table.find_elements(By.CSS_SELECTOR, "thead th")[j].click()  # again: the other way
    assert _column(browser, table, 1) == after[::-1]
    table.find_elements(By.CSS_SELECTOR, "thead th")[head.index("agent")].click()
    assert _column(browser, table, 1) == ["a", "b", "c", "d", "oracle"]
    table.find_elements(By.CSS_SELECTOR, "thead th")[head.index("rank")].click()
    assert _column(browser, table, 0) == ["ref", "=1", "=1", "2", "3"]
    assert _errors(browser) == []


def test_a_script_error_would_be_seen(browser, tmp_path):
    """The console check can fail: a page whose script throws shows up in the browser log."""
    page = tmp_path / "broken.html"
    page.write_text('<!DOCTYPE html><html><head><link rel="icon" href="data:,"></head><body>'
                    "<script>no_such_function();</script></body></html>")
    browser.get(page.as_uri())
    assert any("no_such_function" in e["message"] for e in _errors(browser))
