from pathlib import Path

import pytest

from jaxmarl_lab.core.config import apply_overrides, load_config, parse_overrides
from conftest import ROOT


def test_overrides_are_yaml_typed():
    parsed = parse_overrides(["learner.gamma=0.9", "run.name=abc", "env.num_agents=3",
                              "learner.collaborators=[[1, 2], [], []]", "run.max_chunks=null"])
    data = apply_overrides({"learner": {"gamma": 0.99}}, parsed)
    assert data["learner"]["gamma"] == 0.9 and data["env"]["num_agents"] == 3
    assert data["learner"]["collaborators"] == [[1, 2], [], []]
    assert data["run"] == {"name": "abc", "max_chunks": None}


def test_resolved_config_fills_defaults():
    cfg = load_config(f"{ROOT}/configs/gridworld_cq_lambda.yaml", ["run.num_runs=2"])
    assert cfg.data["learner"]["lambda"] == 0.5 and cfg.data["learner"]["alpha0"] == 0.95
    assert cfg.data["run"]["num_runs"] == 2 and cfg.data["env"]["num_agents"] == 2
    assert cfg.learner_options.lam == 0.5


@pytest.mark.parametrize("name", sorted(p.name for p in Path(ROOT, "configs").glob("*.yaml")))
def test_every_shipped_config_validates(name):
    cfg = load_config(f"{ROOT}/configs/{name}")
    assert cfg.experiment and cfg.data["env"]["id"] and cfg.data["learner"]["id"]
