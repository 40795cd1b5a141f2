"""The tasks docs/replanning.md measures the replanner on after its settings were chosen."""

from pathlib import Path

import pytest

from stl_pi2_ros.scenario.loader import load_scenario

UNSEEN = Path(__file__).resolve().parents[1] / "docs" / "results" / "unseen"


@pytest.mark.parametrize("name, subtasks", [("convoy", 8), ("crossing", 6)])
def test_the_unseen_tasks_load_as_documented(name, subtasks):
    s = load_scenario(UNSEEN / f"{name}.yaml")
    assert s.name == name
    assert s.R == 3 and s.rho_min == 0.02 and s.T == 1000
    assert len(s.task.subtasks) == subtasks
    assert s.cost_name == "energy"
