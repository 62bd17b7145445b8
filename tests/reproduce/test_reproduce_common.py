"""slam_gym.reproduce.common: the seed and KEY=VALUE parsers, the process pool and the Markdown stamp."""

import os
import re

import pytest

from slam_gym.reproduce import common
from slam_gym.reproduce.common import parse_kv, parse_numbers, parse_seeds, pool_map


@pytest.mark.parametrize("text", ["5:2", "3:3", "abc", "1:2:3", "1,x", "-2,1", "1,1", "a:b"])
def test_parse_seeds_refuses_bad_text(text):
    with pytest.raises(ValueError):
        parse_seeds(text)


@pytest.mark.parametrize("text, seeds", [("0:3", [0, 1, 2]), ("10000:10002", [10000, 10001]), ("4", [4]),
                                         ("7,2,5", [7, 2, 5]), (" 1:3 ", [1, 2])])
def test_parse_seeds_valid(text, seeds):
    assert parse_seeds(text) == seeds


def test_parse_kv_reads_json_values_and_refuses_an_item_without_a_key():
    assert parse_kv(["a=1", "b=0.5", "c=true", "d=[1, 2]", "e=after", 'f="x"', "g=a=b"], "--x") == {
        "a": 1, "b": 0.5, "c": True, "d": [1, 2], "e": "after", "f": "x", "g": "a=b"}
    assert parse_kv(None, "--x") == {}
    for bad in ("novalue", "=3"):
        with pytest.raises(SystemExit, match="--env-kwarg must look like KEY=VALUE"):
            parse_kv([bad], "--env-kwarg")


def test_cli_and_training_use_the_one_kv_parser():
    import baselines.train
    import slam_gym.cli

    assert slam_gym.cli.parse_kv is parse_kv
    assert "slam_gym.reproduce.common import parse_kv" in open(baselines.train.__file__).read()


@pytest.mark.parametrize("text", ["abc", "0.1,nan", "1,-1", "inf"])
def test_parse_numbers_refuses(text):
    with pytest.raises(ValueError, match=re.escape(repr(text))):
        parse_numbers(text, 0.0)


def test_parse_numbers_round_trips():
    assert parse_numbers("0.0025,0.03,1e-3", 0.0) == [0.0025, 0.03, 0.001]


def _blas_threads(_):
    from threadpoolctl import threadpool_info

    return sorted({i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"})


def test_pool_in_process_runs_in_order_with_one_blas_thread():
    pytest.importorskip("threadpoolctl")
    assert list(pool_map(abs, [-3, 1, -2])) == [3, 1, 2]
    assert list(pool_map(_blas_threads, [0])) == [[1]]


def test_pool_workers_are_spawned_with_one_blas_thread():
    before = os.environ.get("OPENBLAS_NUM_THREADS")
    got = list(pool_map(os.getenv, ["OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"], jobs=2))
    assert got == ["1", "1", "1"]
    assert sorted(pool_map(abs, [-1, -2, -3, -4], jobs=2, ordered=False)) == [1, 2, 3, 4]
    assert os.environ.get("OPENBLAS_NUM_THREADS") == before  # the parent's setting is restored


@pytest.mark.parametrize("jobs", [0, -1, 1.5, True])
def test_pool_refuses_bad_jobs(jobs):
    with pytest.raises(ValueError, match="jobs must be an integer >= 1"):
        list(pool_map(abs, [1], jobs=jobs))


def test_stamp_names_command_commit_date_and_versions():
    import numpy

    text = common.stamp("slam-gym reproduce mda-fig7 --quick")
    lines = text.splitlines()
    assert lines[0] == "Command: `slam-gym reproduce mda-fig7 --quick`  "
    assert re.fullmatch(r"Commit: ([0-9a-f]{40}( \+ uncommitted changes)?|unknown)  ", lines[1])
    assert re.fullmatch(r"Date: \d{4}-\d\d-\d\d \d\d:\d\d UTC  ", lines[2])
    assert lines[3].startswith("Versions: slam-gym ") and f"numpy {numpy.__version__}" in lines[3]
    assert lines[4].startswith("Machine: ") and f", {os.cpu_count()} CPUs, " in lines[4]


def test_commit_is_unknown_outside_a_checkout(tmp_path):
    assert common.git_commit(tmp_path) == "unknown"


def test_write_markdown_puts_the_stamp_first(tmp_path):
    path = common.write_markdown(tmp_path / "x.md", "# title\n\n| a |\n", "slam-gym bench env")
    text = path.read_text()
    assert text.startswith("Command: `slam-gym bench env`") and text.endswith("# title\n\n| a |\n")


def test_markdown_table():
    assert common.markdown_table(["a", "b"], [[1, "x"], [2.5, None]]) == (
        "| a | b |\n| --- | --- |\n| 1 | x |\n| 2.5 | None |")


def test_commit_says_uncommitted_for_changed_code_but_not_for_changed_docs(tmp_path):
    """A run that writes its page into docs/ (or its tables into baselines/results/) of the checkout leaves the code
    it ran unchanged: no mark; an edited source file is marked."""
    import subprocess

    def git(*args):
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "page.md").write_text("old\n")
    (tmp_path / "baselines" / "results").mkdir(parents=True)
    (tmp_path / "baselines" / "results" / "comparison.csv").write_text("a\n1\n")
    (tmp_path / "baselines" / "agent.py").write_text("y = 1\n")
    (tmp_path / "code.py").write_text("x = 1\n")
    git("add", "-A")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init")
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=tmp_path, capture_output=True, text=True).stdout.strip()
    (tmp_path / "docs" / "page.md").write_text("new figures\n")
    (tmp_path / "baselines" / "results" / "comparison.csv").write_text("a\n2\n")  # the learned policies' tables
    assert common.git_commit(tmp_path / "docs") == head
    (tmp_path / "baselines" / "agent.py").write_text("y = 2\n")  # beside the results: code
    assert common.git_commit(tmp_path / "docs") == head + " + uncommitted changes"
    (tmp_path / "baselines" / "agent.py").write_text("y = 1\n")
    assert common.git_commit(tmp_path / "docs") == head
    (tmp_path / "code.py").write_text("x = 2\n")
    assert common.git_commit(tmp_path / "docs") == head + " + uncommitted changes"
