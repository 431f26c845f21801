"""The README's Python examples run as written (on the CPU device here)."""

import re
from pathlib import Path

import numpy as np

README = (Path(__file__).parents[1] / "README.md").read_text()


def test_readme_python_examples_run():
    blocks = re.findall(r"```python\n(.*?)```", README, re.S)
    assert len(blocks) >= 2
    namespace: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)  # our own documentation
    assert tuple(namespace["x"].shape) == (4096, 13) and np.isfinite(namespace["x"].cpu().numpy()).all()
    assert (
        namespace["env"].step_count.numpy() > 100
    ).all()  # open-loop hover from random states: worlds drift off, flagged
    exec(compile(blocks[1], "README.md", "exec"), namespace)
    action = namespace["action"]
    assert action.shape == (1, 2) and 0.0 <= action[0, 0] <= 1.0 and abs(action[0, 1]) <= 1.0
    print("README planner action", action)
