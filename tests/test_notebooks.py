"""Notebooks run, in a short test mode (no Meshcat), and say what they claim."""

import json
import os
from pathlib import Path

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"


def run_notebook(path: Path) -> dict:
    os.environ["DMP_DRAKE_TEST_MODE"] = "1"
    cells = json.loads(path.read_text())["cells"]
    namespace: dict = {"__name__": "__main__"}
    for cell in cells:
        if cell["cell_type"] == "code":
            exec(compile("".join(cell["source"]), f"{path.name}", "exec"), namespace)
    return namespace


def test_compose_notebook_reaches_an_untrained_goal():
    ns = run_notebook(NOTEBOOKS / "compose_dmp.ipynb")
    # a hand-wired 5 ms Diagram with the K-node Mixer, at a goal and load off the grid
    assert ns["error_with_f2_m"] < 2.5e-3
    t, ee0 = ns["t0"], ns["ee0"]
    assert np.linalg.norm(ee0[-1] - ns["goal_m"]) > 0.05  # without f2 the arm sags


import numpy as np  # noqa: E402


def test_readme_python_example_reaches_the_goal(capsys):
    import re
    readme = (NOTEBOOKS.parent / "README.md").read_text()
    (block,) = re.findall(r"```python\n(.*?)```", readme, re.S)
    namespace: dict = {}
    exec(compile(block, "README.md", "exec"), namespace)
    plant, pc = namespace["plant"], namespace["pc"]
    ee = namespace["arm"].forward_kinematics(plant.GetPositions(pc))
    assert np.linalg.norm(ee - namespace["goal_m"]) < 2e-3
