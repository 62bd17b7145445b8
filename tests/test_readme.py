"""The README's Python example runs as written."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_example_runs():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "README has no python example"
    namespace: dict = {}
    exec(compile(blocks[0], str(README), "exec"), namespace)
    df = namespace["slam_gym"].evaluate("nn", "SlamGym/MdaCircle-v0", seeds=2, episode_steps=20)
    assert len(df) == 2 and "missed_assoc_pct" in df.columns
