"""The coordination-game configs validate and train through the ordinary runner."""

import json

import numpy as np
import pytest
from conftest import config

from jaxmarl_lab.core.errors import ConfigError
from jaxmarl_lab.core.runner import load_run_config, new_run_dir, train


@pytest.mark.parametrize("name", ["penalty_game_ivq.yaml", "climbing_game_ivq.yaml",
                                  "coordination_grid_ivq.yaml",
                                  "coordination_grid_sarsa_lambda.yaml"])
def test_configs_resolve(name):
    cfg = config(name)
    assert cfg.learner_options.temperature == 16.0


def test_train_writes_a_run_directory(tmp_path):
    cfg = config("coordination_grid_ivq.yaml",
                 learner={"n_episodes": 4, "steps_per_chunk": 40},
                 run={"num_runs": 2, "progress": False, "out_dir": str(tmp_path)})
    run_dir = new_run_dir(cfg)
    result = train(cfg, run_dir=run_dir, quiet=True)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert result.summary["finished"] and summary["eval_episodes"] == 2
    assert 0.0 <= summary["p_optimal"] <= 1.0
    assert (run_dir / "figures" / "learning_curve.png").is_file()
    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    assert json.loads(lines[0])["runs"][0]["run"] == 0
    # the resolved config survives its YAML round trip (resume and evaluate read it back)
    assert load_run_config(run_dir).data == cfg.data


def test_bad_learner_value_is_one_sentence():
    with pytest.raises(ConfigError, match="learner.state"):
        config("penalty_game_ivq.yaml", learner={"state": "both"})


def test_envs_learners_and_reproduction_are_registered():
    from jaxmarl_lab.core.registry import list_envs, list_learners
    from jaxmarl_lab.experiments.reproductions import get

    assert {"matrix_game", "coordination_grid"} <= set(list_envs())
    assert {"iq", "jaq", "ivq", "sarsa_lambda"} <= set(list_learners())
    assert get("influence-value-games").name == "influence-value-games"


@pytest.mark.slow
def test_reproduce_influence_value_games_smoke(tmp_path):
    from jaxmarl_lab.cli import main

    assert main(["reproduce", "influence-value-games", "--runs", "4", "--out", str(tmp_path),
                 "--quiet"]) == 0
    (out,) = (tmp_path / "reproduce" / "influence-value-games").iterdir()
    names = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    assert {"summary.json", "report.md", "tables/penalty.csv", "tables/climbing.csv",
            "tables/grid.csv", "figures/fig4_penalty.png", "figures/fig5_climbing.png",
            "figures/fig6_grid_probability.png", "figures/fig7_grid_path.png"} <= names
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["penalty"]) == 3 * 3 * 6 and len(summary["grid"]) == 5 * 5
    for row in summary["grid"]:  # 4 runs: path intervals cut to 4 .. 20 steps
        if row["path_ci95_low"] is not None:
            assert 4 <= row["path_ci95_low"] <= row["mean_path_centre"] \
                <= row["path_ci95_high"] <= 20, row
    assert "near to 0.7" in (out / "report.md").read_text() or "near 0.7" in (
        out / "report.md").read_text()


@pytest.mark.parametrize("name, episodes", [("climbing_game_ivq.yaml", 150),
                                            ("coordination_grid_sarsa_lambda.yaml", 30)])
def test_results_do_not_depend_on_the_chunk_size(name, episodes):
    """A chunk's draws are functions of a run's key and step count alone, so the same runs
    cut into other chunks learn the same tables and evaluate alike."""
    finals = []
    for chunk in (40, 70):
        cfg = config(name, learner={"n_episodes": episodes, "steps_per_chunk": chunk,
                                    "eval_episodes": 20},
                     run={"num_runs": 3, "progress": False})
        finals.append(train(cfg, quiet=True).state)
    a, b = finals
    assert int(a.episode.min()) == episodes
    for field in ("q", "counts", "eligibility", "curve", "curve_steps", "step"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    learner = cfg.learner_spec.learner
    assert learner.summarize(a) == learner.summarize(b)  # the evaluation episodes too
