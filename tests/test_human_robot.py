"""Human-robot CQ(lambda) (paper 004): the switching rule at the threshold, the advisor
model, the max-combination of the robot's and the advisor's values, the stage protocol,
and that the robot learns."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmarl_lab
from jaxmarl_lab.core.config import Resolved, validate_model
from jaxmarl_lab.core.errors import ConfigError
from jaxmarl_lab.core.registry import learner_spec
from jaxmarl_lab.core.runner import load_run_config, train
from jaxmarl_lab.learners.tabular import human_robot as H
from jaxmarl_lab.learners.tabular.q_lambda import TableLayout
from conftest import config


def setup(**options):
    env, params = jaxmarl_lab.make("bag_shaking")
    spec = learner_spec("human_robot_cq_lambda")
    opts = validate_model(spec.options, options)
    return spec.learner, spec.learner.init(jax.random.PRNGKey(0), env, params, opts), params


#: the human's uniforms (``_next_trial``'s ``u``)
TRIAL_U = jnp.array([0.3, 0.6])


def step(learner, state, seed=0):
    """One ``update`` with the draws of a one-step chunk."""
    keys, u = learner.q.chunk_draws(state.inner, 1)
    return learner.update(state, keys[0], u[0],
                          jax.random.uniform(jax.random.PRNGKey(seed), (2,)))


def test_success_average_is_eq5_over_the_last_n_trials():
    returns = jnp.array([0.0, 20.0, 0.0, 100.0, 40.0, 0.0])
    assert float(H.success_average(returns, jnp.int32(6), 4)) == pytest.approx(2 / 4)
    assert float(H.success_average(returns, jnp.int32(4), 4)) == pytest.approx(2 / 4)
    assert float(H.success_average(returns, jnp.int32(2), 4)) == pytest.approx(1 / 2)  # < N
    assert float(H.success_average(returns, jnp.int32(0), 4)) == 0.0  # no trial yet


@pytest.mark.parametrize("threshold, called", [(0.5, False), (0.5001, True), (0.0, False)])
def test_the_human_is_called_below_the_threshold_only(threshold, called):
    learner, state, _ = setup(training_trials=4, collaboration_trials=4, testing_trials=2,
                              window=4, threshold=threshold)
    inner = state.inner
    # four trials done, two of them successful: L_ave = 0.5; the fifth trial is collaboration
    inner = inner.replace(episode=jnp.array([4]),
                          returns=inner.returns.at[0, :4].set(jnp.array([20.0, 0, 60, 0])))
    new = learner._next_trial(state.replace(inner=inner), jnp.bool_(True), TRIAL_U)
    assert bool(new.intervened[4]) == called
    assert int(new.process) == (H.ADVISOR if called else H.ROBOT)
    original = np.array([30.0, 1000.0, 1500.0])
    assert np.allclose(np.asarray(new.settings[4]), original) != called
    assert np.allclose(H._settings(new.inner.env_params), new.settings[4])


def test_no_call_outside_the_collaboration_stage():
    learner, state, _ = setup(training_trials=4, collaboration_trials=4, testing_trials=2,
                              window=4, threshold=1.0)
    for done in (2, 8):  # training and testing: L_ave = 0 < 1, yet no call
        inner = state.inner.replace(episode=jnp.array([done]))
        new = learner._next_trial(state.replace(inner=inner), jnp.bool_(True), TRIAL_U)
        assert int(new.process) == H.ROBOT and not bool(new.intervened[done])


@pytest.mark.parametrize("threshold, called", [(0.9, True), (0.0, False)])
def test_with_no_training_trial_the_first_trial_is_decided_by_eq6(threshold, called):
    learner, state, _ = setup(training_trials=0, collaboration_trials=3, testing_trials=1,
                              threshold=threshold, skill=1.0)
    assert bool(state.intervened[0]) == called  # L_ave = 0 before any trial
    assert int(state.process) == (H.ADVISOR if called else H.ROBOT)
    expert = H.suggest(TRIAL_U, state.advisor)  # skill 1: the expert whatever the draw
    assert np.allclose(H._settings(state.inner.env_params),
                       expert if called else [30.0, 1000.0, 1500.0])
    state, _ = jax.jit(learner.train_chunk)(state)  # and the run goes on from there
    assert int(state.inner.episode[0]) > 0 and bool(state.intervened[0]) == called



def test_the_advisor_keeps_its_trial_and_settings_until_it_ends_then_the_robots_return():
    learner, state, _ = setup(training_trials=2, collaboration_trials=4, testing_trials=1,
                              window=2, threshold=0.5, skill=1.0)
    original, expert = [30.0, 1000.0, 1500.0], [50.0, 1000.0, 1500.0]
    # two failed trials: L_ave = 0 < 0.5, the skilled human is called for trial 2
    called = learner._next_trial(state.replace(inner=state.inner.replace(
        episode=jnp.array([2]))), jnp.bool_(True), TRIAL_U)
    assert int(called.process) == H.ADVISOR
    np.testing.assert_allclose(H._settings(called.inner.env_params), expert)
    # a step inside trial 2 (no trial ended): the advisor still acts, with its settings
    during = learner._next_trial(called, jnp.bool_(False), TRIAL_U)
    assert int(during.process) == H.ADVISOR
    np.testing.assert_allclose(H._settings(during.inner.env_params), expert)
    # trial 2 succeeds: L_ave over trials 1, 2 = 1 >= 0.5, the robot runs trial 3 with its
    # own settings again
    inner = during.inner.replace(episode=jnp.array([3]),
                                 returns=during.inner.returns.at[0, :3].set(100.0))
    after = learner._next_trial(during.replace(inner=inner), jnp.bool_(True), TRIAL_U)
    assert int(after.process) == H.ROBOT and not bool(after.intervened[3])
    np.testing.assert_allclose(H._settings(after.inner.env_params), original)
    np.testing.assert_allclose(after.settings[3], original)

def test_the_advisor_suggests_the_expert_setting_when_skilled_and_stays_in_range():
    _, state, _ = setup(skill=1.0)
    keys = jax.random.uniform(jax.random.PRNGKey(3), (4000, 2))
    expert = jax.vmap(lambda k: H.suggest(k, state.advisor))(keys)
    assert np.allclose(np.asarray(expert), [50.0, 1000.0, 1500.0])  # the robot's speed ratio
    novice = np.asarray(jax.vmap(lambda k: H.suggest(k, state.advisor.replace(
        skill=jnp.float32(0.0))))(keys))
    assert novice[:, 0].min() >= 10 and novice[:, 0].max() <= 50
    assert novice[:, 1:].min() >= 100 and novice[:, 1:].max() <= 1500
    assert novice[:, 0].mean() == pytest.approx(30, abs=1) and novice[:, 2].mean() == \
        pytest.approx(800, abs=30)
    np.testing.assert_allclose(novice[:, 1], np.maximum(novice[:, 2] * 2 / 3, 100), rtol=1e-6)
    half = np.asarray(jax.vmap(lambda k: H.suggest(k, state.advisor.replace(
        skill=jnp.float32(0.5))))(keys))
    assert half[:, 0].min() >= 30 and half[:, 2].min() >= 800  # halfway to the expert


def test_robot_takes_the_entrywise_max_of_its_and_the_advisors_values():
    # alpha = 0 freezes the acting table's own update, leaving only eq. (4)
    learner, state, _ = setup(alpha0=1e-9)
    rng = np.random.default_rng(0)
    shape = state.advisor_table.shape  # the layout of the allowed pairs (TableLayout)
    mine, advisor = (jnp.asarray(rng.normal(size=shape), jnp.float32) for _ in range(2))
    state = state.replace(inner=state.inner.replace(q=mine[None]), advisor_table=advisor)
    new, _ = step(learner, state)  # the robot acts
    np.testing.assert_allclose(learner.robot_table(new), np.maximum(mine, advisor), atol=1e-6)
    np.testing.assert_allclose(new.advisor_table, advisor)  # the advisor's table is its own
    # the advisor acts: its table stays, the robot's becomes the max
    new, _ = step(learner, state.replace(process=jnp.int32(H.ADVISOR)))
    np.testing.assert_allclose(new.advisor_table, advisor, atol=1e-6)
    np.testing.assert_allclose(learner.robot_table(new), np.maximum(mine, advisor), atol=1e-6)


def test_only_the_acting_process_learns_and_the_tables_keep_their_slots():
    learner, state, _ = setup(training_trials=0, collaboration_trials=2, testing_trials=1,
                              threshold=1.0, alpha0=0.5)
    robot = jnp.full(state.advisor_table.shape, -5.0)  # below anything a step can make
    advisor = jnp.full(state.advisor_table.shape, -5.0)
    state = state.replace(inner=state.inner.replace(q=robot[None]), advisor_table=advisor)
    for process, learns in ((H.ROBOT, "robot"), (H.ADVISOR, "advisor")):
        new, _ = step(learner, state.replace(process=jnp.int32(process)))
        changed_robot = np.asarray(learner.robot_table(new)) != -5.0
        changed_advisor = np.asarray(new.advisor_table) != -5.0
        assert changed_robot.sum() == 1  # its own update, or eq. (4) from the advisor's
        assert changed_advisor.sum() == (1 if learns == "advisor" else 0)
    # a trial's end that calls the human changes who acts, not where the tables are
    robot, advisor = jnp.full_like(robot, 2.0), jnp.full_like(advisor, 1.0)
    state = state.replace(inner=state.inner.replace(q=robot[None]), advisor_table=advisor,
                          process=jnp.int32(H.ROBOT))  # (trial 0 went to the advisor)
    new = learner._next_trial(state, jnp.bool_(True), TRIAL_U)  # L_ave = 0 < 1: called
    assert int(new.process) == H.ADVISOR
    np.testing.assert_array_equal(learner.robot_table(new), robot)
    np.testing.assert_array_equal(new.advisor_table, advisor)
    kept = learner._next_trial(state, jnp.bool_(False), TRIAL_U)  # no trial ended: no change
    assert int(kept.process) == H.ROBOT
    # with the adaptive rate each process counts its own visits; with the constant one a
    # single count serves both and the advisor's stays 0
    for rate in ("adaptive", "constant"):
        counted, fresh, _ = setup(learning_rate=rate)
        for process in (H.ROBOT, H.ADVISOR):
            new, _ = step(counted, fresh.replace(process=jnp.int32(process)))
            robot_visits = float(new.inner.count.sum())
            advisor_visits = float(new.advisor_count.sum())
            own = process == H.ROBOT or rate == "constant"
            assert (robot_visits, advisor_visits) == ((1.0, 0.0) if own else (0.0, 1.0))


def _protocol(runs=24, seed=0, **learner):
    cfg = Resolved({"experiment": "t", "env": {"id": "bag_shaking"},
                    "learner": {"id": "human_robot_cq_lambda", **learner},
                    "run": {"num_runs": runs, "seed": seed, "progress": False}})
    return train(cfg, quiet=True).state


@pytest.mark.parametrize("threshold, process, first", [(1.0, H.ADVISOR, 11), (0.0, H.ROBOT, 18)])
def test_a_trials_first_action_comes_from_the_table_of_the_process_that_runs_it(
        threshold, process, first):
    # greedy, no learning to speak of; the robot's best first move is 18, the advisor's 11
    learner, state, _ = setup(training_trials=0, collaboration_trials=2, testing_trials=1,
                              threshold=threshold, epsilon=0.0, alpha0=1e-9)
    layout = TableLayout.of(state.inner.env)
    centre = jnp.zeros(1, jnp.int32)
    robot = layout.at(state.inner.q, centre, jnp.array([18])).set(2.0)
    advisor = layout.at(state.inner.q, centre, jnp.array([11])).set(1.0)[0]
    inner = state.inner.replace(q=robot, env_state=state.inner.env_state.replace(
        time=jnp.array([99])))  # the trial's last step (max_steps 100)
    new, _ = step(learner, state.replace(inner=inner, advisor_table=advisor))
    assert int(new.inner.episode[0]) == 1 and int(new.process) == process
    assert int(new.inner.obs[0]) == 0 and int(new.inner.action[0]) == first


def test_the_runners_groups_count_only_the_tables_a_step_passes_over():
    """The runner sizes CPU groups by ``working_set_bytes``: Q(lambda)'s Q and trace (the
    counts are touched at one entry a step), plus the advisor's table, plus both counts
    where the adaptive rate selects the acting one with the table."""
    learner, state, _ = setup()
    inner = state.inner
    assert learner.q.working_set_bytes(inner) == inner.q.nbytes + inner.trace.nbytes
    assert learner.working_set_bytes(state) == 3 * inner.q.nbytes
    adaptive, counted, _ = setup(learning_rate="adaptive")
    assert adaptive.working_set_bytes(counted) == 5 * inner.q.nbytes


@pytest.mark.slow
def test_protocol_calls_the_human_only_in_collaboration_and_the_robot_learns():
    state = _protocol()
    rewards, times, called = H.trial_records(state)
    assert np.isfinite(rewards).all() and rewards.shape == (24, 75)
    assert not called[:, :10].any() and not called[:, 50:].any() and called[:, 10:50].any()
    settings = np.asarray(state.settings)
    assert np.allclose(settings[~called], [30.0, 1000.0, 1500.0])
    assert (times > 0).all() and set(np.unique(rewards)) <= set(range(0, 101, 20))
    assert rewards[:, 50:].mean() > 55  # a random policy earns about 30
    rows = {r["stage"]: r for r in H.stage_table(state)}
    assert rows["training"]["intervention_rate_mean"] == 0
    assert 0 < rows["collaboration"]["intervention_rate_mean"] < 1


def test_plain_q_lambda_learns_the_bag_too():
    cfg = Resolved({"experiment": "t", "env": {"id": "bag_shaking"},
                    "learner": {"id": "q_lambda", "alpha0": 0.05, "gamma": 0.9,
                                "learning_rate": "constant", "exploration": "epsilon_greedy",
                                "epsilon": 0.1, "n_episodes": 25, "steps_per_chunk": 500},
                    "run": {"num_runs": 64, "progress": False}})
    rewards, _ = H.episode_records(train(cfg, quiet=True).state)
    assert rewards[:, -5:].mean() > 50  # a random policy earns about 30


@pytest.mark.parametrize("exploration", ["epsilon_greedy", "softmax"])
def test_exploration_never_picks_an_action_the_move_rules_forbid(exploration):
    env, _ = jaxmarl_lab.make("bag_shaking")
    spec = learner_spec("q_lambda")
    learner = spec.learner
    opts = validate_model(spec.options, {"exploration": exploration, "epsilon": 1.0,
                                         "temperature": 100.0})
    hyper = learner.hyper(opts, 1)
    static = learner.init(jax.random.PRNGKey(0), env, env.default_params(), opts).static
    states = jnp.tile(jnp.arange(19), 500)
    rows = jax.random.normal(jax.random.PRNGKey(1), (states.shape[0], 38))
    u = jax.random.uniform(jax.random.PRNGKey(2), (states.shape[0], 2))
    actions = learner._select(static, u, rows, hyper,
                              jnp.zeros(states.shape[0], jnp.int32),
                              learner.valid_actions(env, states))
    mask = np.asarray(env.action_mask)
    assert mask[np.asarray(states), np.asarray(actions)].all()
    # and every allowed action of the centre is drawn: the draw covers the valid set
    assert len(set(np.asarray(actions)[np.asarray(states) == 0].tolist())) == 36


def test_bad_learner_options():
    with pytest.raises(ConfigError, match="n_episodes"):
        Resolved({"experiment": "t", "env": {"id": "bag_shaking"},
                  "learner": {"id": "human_robot_cq_lambda", "n_episodes": 3},
                  "run": {}})
    with pytest.raises(ConfigError, match="bag_shaking"):
        Resolved({"experiment": "t", "env": {"id": "gridworld"},
                  "learner": {"id": "human_robot_cq_lambda"}, "run": {}})
    with pytest.raises(ConfigError, match="count"):
        Resolved({"experiment": "t", "env": {"id": "bag_shaking"},
                  "learner": {"id": "human_robot_cq_lambda", "count": "episodes"}, "run": {}})
    with pytest.raises(ConfigError, match="speed_range"):
        Resolved({"experiment": "t", "env": {"id": "bag_shaking"},
                  "learner": {"id": "human_robot_cq_lambda", "speed_range": [1500, 100]},
                  "run": {}})


@pytest.mark.slow
def test_resume_from_the_bag_config_equals_uninterrupted(tmp_path):
    def cfg(**run):
        return config("bag_shaking_human_robot.yaml",
                      learner={"training_trials": 3, "collaboration_trials": 4,
                               "testing_trials": 2, "steps_per_chunk": 150},
                      run={"num_runs": 4, "progress": False, "checkpoint_every": 1,
                           "out_dir": str(tmp_path / "runs"), **run})

    full = train(cfg(), quiet=True)
    first = train(cfg(max_chunks=2, name="cut"), tmp_path / "cut", quiet=True)
    assert not first.summary["finished"]
    resumed = train(load_run_config(tmp_path / "cut", ["run.max_chunks=null"]), tmp_path / "cut",
                    resume=True, quiet=True)
    assert resumed.summary["finished"]
    for a, b in zip(jax.tree.leaves(full.state), jax.tree.leaves(resumed.state)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert (tmp_path / "cut" / "figures" / "learning_curve.png").is_file()
    assert (tmp_path / "cut" / "figures" / "interventions.png").is_file()
    from jaxmarl_lab.experiments.evaluate import evaluate

    result = evaluate(tmp_path / "cut", episodes=4)  # greedy robot, its table + the advisor's
    assert result["max_steps"] == 100 and 0 <= result["agents"][0]["success_rate"] <= 1


@pytest.mark.slow
def test_reproduce_writes_tables_figures_and_report(tmp_path, monkeypatch):
    from jaxmarl_lab.cli import main
    from jaxmarl_lab.experiments import human_robot_cq_lambda as E

    monkeypatch.setattr(E, "THRESHOLDS", (0.0, 1.0))
    monkeypatch.setattr(E, "SKILLS", (0.0, 1.0))
    assert main(["reproduce", "human-robot-cq-lambda", "--runs", "5", "--out", str(tmp_path),
                 "--quiet"]) == 0
    (out,) = (tmp_path / "reproduce" / "human-robot-cq-lambda").iterdir()
    for name in ("tables/stages.csv", "tables/tests.csv", "tables/heatmap.csv", "report.md",
                 "summary.json", "figures/reward_per_trial.png",
                 "figures/time_and_interventions.png", "figures/heatmap_threshold_skill.png"):
        assert (out / name).is_file(), name
    import json

    summary = json.loads((out / "summary.json").read_text())
    stages = {(r["experiment"], r["stage"], r["measure"]): r for r in summary["stages"]}
    assert stages[("CQ(lambda)", "collaboration", "intervention_rate")]["paper_mean"] == 0.325
    assert stages[("Q(lambda)", "all 25 trials", "reward")]["paper_mean"] == 50.4
    heat = (out / "tables" / "heatmap.csv").read_text().splitlines()
    assert len(heat) == 1 + 4  # a row per (threshold, skill) cell
    # Lambda = 0 never calls the human
    assert all(float(r["intervention_rate_mean"]) == 0 for r in summary_rows(out)
               if float(r["threshold"]) == 0)
    assert "paper" in (out / "report.md").read_text()


def summary_rows(out):
    import csv

    with open(out / "tables" / "heatmap.csv") as f:
        return list(csv.DictReader(f))


def test_the_reproductions_curves_keep_to_each_measures_range(tmp_path, monkeypatch):
    """Rewards 0 or 1 in every trial are no share: the reward band is cut to the rewards'
    range (a t interval), the times' to >= 0, the calls' to [0, 1]."""
    from jaxmarl_lab.experiments import human_robot_cq_lambda as E

    drawn = {}
    monkeypatch.setattr(E, "learning_curves", lambda panels, path, *a, bounds=None, **k:
                        drawn.update({path.name: [p.get("bounds", bounds) for p in panels]}))
    monkeypatch.setattr(E, "heatmaps", lambda *a, **k: None)
    ranges = H.measure_ranges(config("bag_shaking_human_robot.yaml").build_env()[1])
    x = np.ones((3, 4))
    heat = [dict.fromkeys(("collaboration_reward_mean", "testing_reward_mean",
                           "intervention_rate_mean"), 0.0)] * (len(E.THRESHOLDS) * len(E.SKILLS))
    E._figures(x, x, x.astype(bool), x, np.array([2, 2]), heat, ranges, tmp_path)
    assert drawn == {"reward_per_trial.png": [(0.0, None), (0.0, None)],
                     "time_and_interventions.png": [(0.0, None), (0.0, 1.0)]}
