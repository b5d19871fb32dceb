import os

import pytest

from jaxmarl_lab.core.config import Resolved, read_yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def config(name: str, **sections) -> Resolved:
    """A config from configs/ with some keys replaced, e.g. run={"num_runs": 2}."""
    data = read_yaml(os.path.join(ROOT, "configs", name))
    for section, values in sections.items():
        data.setdefault(section, {}).update(values)
    return Resolved(data)


@pytest.fixture
def tiny_cfg(tmp_path):
    """Two robots, CQ(lambda), few episodes: a run takes a second or two."""
    return config("gridworld_cq_lambda.yaml",
                  learner={"n_episodes": 6, "steps_per_chunk": 200},
                  run={"num_runs": 3, "progress": False, "out_dir": str(tmp_path / "runs"),
                       "checkpoint_every": 1})
