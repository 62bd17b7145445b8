"""The README's Python examples run as written, and its links point to files that exist."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_examples_run():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) >= 2, "README has no python tour and training example"
    namespace: dict = {}
    for block in blocks:  # one namespace, in order: the training example reuses the tour's imports
        exec(compile(block, str(README), "exec"), namespace)
    df = namespace["slam_gym"].evaluate("nn", "SlamGym/MdaCircle-v0", seeds=2, episode_steps=20)
    assert len(df) == 2 and "missed_assoc_pct" in df.columns
    assert namespace["model"].num_timesteps == 32  # the SB3 example trained for the steps it asked


def test_readme_links_exist():
    links = re.findall(r"\]\(([^)#]+)\)", README.read_text())
    assert links
    missing = [link for link in links if not link.startswith("http") and not (README.parent / link).exists()]
    assert not missing, missing


def test_readme_is_for_users():
    assert len(README.read_text().splitlines()) <= 150  # measured figures live in docs/results
