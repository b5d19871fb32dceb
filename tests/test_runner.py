"""Runner: determinism, vmap independence, resume bit for bit, run directory, metrics."""

import json
import shutil

import jax
import numpy as np
import pytest

from jaxmarl_lab.core import checkpoint
from jaxmarl_lab.core.runner import init_states, train
from conftest import config


def leaves_equal(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_same_seed_twice_is_identical(tiny_cfg):
    a = train(tiny_cfg, quiet=True).state
    b = train(tiny_cfg, quiet=True).state
    leaves_equal(a, b)
    assert int(np.asarray(a.episode).min()) == 6


def test_run_inside_the_batch_equals_the_run_alone(tiny_cfg):
    batched = train(tiny_cfg, quiet=True).state
    learner = tiny_cfg.learner_spec.learner
    alone = init_states(tiny_cfg, run_indices=[2])
    chunk = jax.jit(jax.vmap(learner.train_chunk))
    while int(jax.vmap(learner.progress)(alone)[0][0]) < 12:
        alone, _ = chunk(alone)
    leaves_equal(jax.tree.map(lambda x: x[2:3], batched), alone)


@pytest.mark.slow
def test_groups_repacked_as_runs_finish_equal_one_call_and_compile_once():
    """Runs in groups of 2, repacked as they finish (7 runs: 4 groups down to 1), equal the
    same runs in one call; moving rows between groups compiles once per layout of the full
    state, not per repack (eager indexing with a new length every repack cost seconds each
    in a 1000-run reproduction). With several devices (the CLI's default on a CPU, which a
    test of the CLI run first in this process sets) there are two layouts: the state as
    init made it, and as the scatter of the placed groups leaves it."""
    from jaxmarl_lab.core import runner

    def cfg(group):
        return config("gridworld_cq_lambda.yaml",
                      learner={"n_episodes": 8, "steps_per_chunk": 50},
                      run={"num_runs": 7, "progress": False, "group_size": group})

    one_call = train(cfg(None), quiet=True).state
    compiled = runner._put_rows._cache_size(), runner._take_rows._cache_size()
    grouped = train(cfg(2), quiet=True).state
    leaves_equal(one_call, grouped)
    episodes = np.asarray(grouped.episode)
    assert (episodes == 8).all()
    layouts = 1 if len(jax.local_devices()) == 1 else 2
    assert runner._put_rows._cache_size() - compiled[0] <= layouts
    assert runner._take_rows._cache_size() - compiled[1] <= layouts
    compiled = runner._put_rows._cache_size(), runner._take_rows._cache_size()
    train(cfg(2), quiet=True)  # the same repacks again: nothing new
    assert (runner._put_rows._cache_size(), runner._take_rows._cache_size()) == compiled


def test_resume_equals_uninterrupted(tiny_cfg, tmp_path):
    full = train(tiny_cfg, quiet=True)
    cut = config("gridworld_cq_lambda.yaml",
                 learner={"n_episodes": 6, "steps_per_chunk": 200},
                 run={"num_runs": 3, "progress": False, "out_dir": str(tmp_path / "runs"),
                      "checkpoint_every": 1, "max_chunks": 3, "name": "cut"})
    first = train(cut, tmp_path / "cut", quiet=True)
    assert first.chunks == 3 and not first.summary["finished"]
    from jaxmarl_lab.core.runner import load_run_config

    with open(tmp_path / "cut" / "metrics.jsonl", "a") as f:
        f.write('{"chunk": 4, "runs": [{"ru')  # a line cut short by a crash
    cfg = load_run_config(tmp_path / "cut", ["run.max_chunks=null"])
    resumed = train(cfg, tmp_path / "cut", resume=True, quiet=True)
    assert resumed.summary["finished"] and resumed.chunks == full.chunks
    leaves_equal(full.state, resumed.state)
    lines = [json.loads(x) for x in (tmp_path / "cut" / "metrics.jsonl").read_text().splitlines()]
    assert [x["chunk"] for x in lines] == list(range(1, full.chunks + 1))
    # wall times go on from the first session's, and the summary's covers both
    walls = [x["wall_time"] for x in lines]
    assert walls == sorted(walls) and resumed.summary["wall_time_s"] >= walls[-1]



def _cut_run(tmp_path, chunks: int = 3):
    """The tiny config cut after ``chunks`` chunks, a checkpoint after each."""
    cut = config("gridworld_cq_lambda.yaml",
                 learner={"n_episodes": 6, "steps_per_chunk": 200},
                 run={"num_runs": 3, "progress": False, "out_dir": str(tmp_path / "runs"),
                      "checkpoint_every": 1, "max_to_keep": 5, "max_chunks": chunks,
                      "name": "cut"})
    train(cut, tmp_path / "cut", quiet=True)
    return tmp_path / "cut"


def _damage(step_dir, how: str):
    """Damage one checkpoint as a disk error or an edit would."""
    if how == "metadata":
        (step_dir / "state" / "_METADATA").write_text("")
    else:  # the array data: every byte of every data file flipped
        files = [f for f in (step_dir / "state").rglob("*") if f.is_file()
                 and "/d/" in str(f)]
        assert files
        for f in files:
            f.write_bytes(bytes(b ^ 0xFF for b in f.read_bytes()))


#: tensorstore's reader of damaged data can call back after its event loop closed, and after
#: pytest has put its own per-test unraisable hook back over the one checkpoint.py installs
#: for the rest of a CLI process (users never see it); only that traceback is ignored here
LATE_LOOP_CALLBACK = ("ignore:(?s)Exception ignored in.*Event loop is closed"
                      ":pytest.PytestUnraisableExceptionWarning")


@pytest.mark.parametrize("how", ["metadata", pytest.param(
    "data", marks=[pytest.mark.slow, pytest.mark.filterwarnings(LATE_LOOP_CALLBACK)])])
def test_a_damaged_latest_checkpoint_resumes_from_the_newest_readable_one(tiny_cfg, tmp_path,
                                                                          capsys, how):
    """A damaged last checkpoint: the resume warns in one line naming it and its cause,
    moves it into checkpoints/damaged (so chunk 3 can be saved again), goes on from
    checkpoint 2 and ends as the uninterrupted run, metrics included."""
    from jaxmarl_lab.core.runner import load_run_config

    full = train(tiny_cfg, quiet=True)
    run_dir = _cut_run(tmp_path)
    _damage(run_dir / "checkpoints" / "3", how)
    capsys.readouterr()
    resumed = train(load_run_config(run_dir, ["run.max_chunks=null"]), run_dir, resume=True,
                    quiet=True)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning: checkpoint 3 in ")
    assert "cannot be read (" in err[0] and "resuming from checkpoint 2" in err[0]
    assert (run_dir / "checkpoints" / "damaged" / "3").is_dir()
    leaves_equal(full.state, resumed.state)
    lines = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [x["chunk"] for x in lines] == list(range(1, full.chunks + 1))


def test_a_damaged_checkpoint_is_one_sentence_when_nothing_older_can_be_read(tmp_path):
    """Every checkpoint damaged: a resume is one ConfigError naming each; reading a
    damaged one without falling back (evaluation) names it and the way out."""
    from jaxmarl_lab.core.errors import ConfigError
    from jaxmarl_lab.core.runner import load_run_config

    run_dir = _cut_run(tmp_path, chunks=2)
    for step in (1, 2):
        _damage(run_dir / "checkpoints" / str(step), "metadata")
    cfg = load_run_config(run_dir, ["run.max_chunks=null"])
    with pytest.raises(ConfigError, match=r"no checkpoint in .* can be read \(2: .*; 1: .*\): "
                                          "they are damaged"):
        train(cfg, run_dir, resume=True, quiet=True)
    mgr = checkpoint.manager(run_dir / "checkpoints", 5)
    with pytest.raises(ConfigError, match=r"checkpoint 2 in .* cannot be read \(.*\): it is "
                                          r"damaged .*train --resume"):
        checkpoint.restore(mgr, init_states(cfg))



def test_a_restored_state_is_uncommitted_like_a_fresh_one(tmp_path):
    """Committed to one device, a restored state could not be repacked with groups split
    over several (a resume crashed once some runs had finished); from an array target or
    from a sweep's shape-only target alike."""
    run_dir = _cut_run(tmp_path, chunks=1)
    cfg = config("gridworld_cq_lambda.yaml", learner={"n_episodes": 6},
                 run={"num_runs": 3})
    fresh = init_states(cfg)
    mgr = checkpoint.manager(run_dir / "checkpoints", 5)
    shapes = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), fresh)
    for like in (fresh, shapes):
        state, meta = checkpoint.restore(mgr, like)
        assert meta["chunk"] == 1
        assert not any(x.committed for x in jax.tree.leaves(state))

def test_summary_markdown_holds_every_value_of_the_summary():
    from jaxmarl_lab.core.runner import summary_markdown

    md = summary_markdown({
        "experiment": "x", "finished": True,
        "best": {"point": 0, "values": {"learner.alpha0": 0.5}, "m_ci95": [0.0, 0.65762]},
        "agents": [{"agent": 0, "a": 1.23456}, {"agent": 1, "a": 2, "b": None}],
        "evaluation": {"team": {"success_rate": 0.5}, "agents": [{"agent": 0}]}})
    for row in ("| finished | true |", "| best.values.learner.alpha0 | 0.5 |",
                "| best.m_ci95 | [0, 0.6576] |", "| evaluation.team.success_rate | 0.5 |",
                "## agents", "| agent | a | b |", "| 0 | 1.235 |  |", "## evaluation.agents"):
        assert row in md, row


def test_a_non_finite_stop_says_whether_a_checkpoint_was_kept():
    from jaxmarl_lab.core.errors import NonFiniteError

    kept = NonFiniteError(run=1, step=200, name="q", chunk=2)
    assert str(kept).endswith("training stopped and the last good checkpoint was kept")
    lost = NonFiniteError(run=1, step=200, name="q", chunk=2, kept=False)
    assert str(lost).endswith("training stopped before any checkpoint was written")


def test_read_metrics_gives_runs_by_chunks_with_gaps_as_nan(tmp_path):
    from jaxmarl_lab.core.runner import read_metrics

    path = tmp_path / "metrics.jsonl"
    path.write_text(
        '{"chunk": 1, "runs": [{"run": 0, "a": 1.0, "b": "x"}, {"run": 1, "a": 2}]}\n'
        '{"chunk": 2, "runs": [{"run": 1, "a": 3.5}]}\n'
        '{"chunk": 3, "runs": [{"ru\n')  # cut short by a crash
    chunks, values = read_metrics(path, ["a", "b"], num_runs=2)
    assert chunks.tolist() == [1, 2]
    np.testing.assert_array_equal(values["a"], [[1.0, np.nan], [2.0, 3.5]])
    assert np.isnan(values["b"]).all()  # not numeric
    # rows named by the file's run ids: a process's share, a sweep point's runs
    chunks, values = read_metrics(path, ["a"], num_runs=1, runs=[1])
    np.testing.assert_array_equal(values["a"], [[2.0, 3.5]])

def test_run_directory_layout_and_metrics(tiny_cfg, tmp_path):
    run_dir = tmp_path / "run"
    result = train(tiny_cfg, run_dir, quiet=True)
    assert {p.name for p in run_dir.iterdir()} >= {"config.yaml", "metrics.jsonl", "figures",
                                                   "checkpoints", "summary.json", "summary.md"}
    assert (run_dir / "figures" / "learning_curve.png").stat().st_size > 10_000
    assert "steps_to_optimality_mean" in (run_dir / "summary.md").read_text()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["finished"] and summary["num_runs"] == 3
    assert {a["agent"] for a in summary["agents"]} == {0, 1}
    n = tiny_cfg.learner_options.n_episodes  # the two measures' units, said where they are
    assert summary["units"]["steps_to_optimality"].startswith(f"episodes (a run that never "
                                                              f"got there counts n_episodes "
                                                              f"+ 1 = {n + 1})")
    assert "env steps per episode" in summary["units"]["steps_to_near_optimality"]
    first = json.loads((run_dir / "metrics.jsonl").read_text().splitlines()[0])
    assert first["chunk"] == 1 and [r["run"] for r in first["runs"]] == [0, 1, 2]
    assert "episodes/agent1" in first["runs"][0] and "mean_abs_td/agent0" in first["runs"][0]
    mgr = checkpoint.manager(run_dir / "checkpoints", 3)
    restored, meta = checkpoint.restore(mgr, init_states(tiny_cfg))
    assert meta["chunk"] == result.chunks and meta["config"]["learner"]["id"] == "cq_lambda"
    leaves_equal(restored, result.state)


def test_non_finite_values_stop_the_run(tmp_path):
    cfg = config("gridworld_cq_lambda.yaml",
                 env={"reward_target": 3.0e38},  # the values overflow to inf
                 learner={"n_episodes": 3, "steps_per_chunk": 200},
                 run={"num_runs": 2, "progress": False, "checkpoint_every": 1})
    from jaxmarl_lab.core.errors import NonFiniteError

    with pytest.raises(NonFiniteError, match="non-finite value in") as info:
        train(cfg, tmp_path / "nan", quiet=True)
    assert info.value.run in (0, 1) and info.value.step > 0


@pytest.mark.slow
def test_drop_run_takes_out_the_diverging_run_and_trains_the_others(tmp_path):
    """``run.on_nonfinite: drop_run``: run 1 of 3 gets an infinite reward (its own env
    params, traced); it is dropped and reported, the other two finish as they would alone."""
    import jax.numpy as jnp

    cfg = config("gridworld_cq_lambda.yaml",
                 learner={"n_episodes": 3, "steps_per_chunk": 200},
                 run={"num_runs": 3, "progress": False, "checkpoint_every": 1,
                      "on_nonfinite": "drop_run"})
    _, params = cfg.build_env()
    rewards = jnp.array([params.reward_target, jnp.inf, params.reward_target])
    per_run = jax.tree.map(lambda x: jnp.broadcast_to(x, (3, *jnp.shape(x))), params)
    per_run = per_run.replace(reward_target=rewards)
    result = train(cfg, tmp_path / "drop", quiet=True, env_params=per_run)
    assert result.summary["finished"]
    (dropped,) = result.summary["dropped_runs"]
    assert dropped["run"] == 1 and dropped["chunk"] >= 1
    assert result.summary["num_runs"] == 2  # the learner's summary leaves run 1 out
    clean = train(config("gridworld_cq_lambda.yaml",
                         learner={"n_episodes": 3, "steps_per_chunk": 200},
                         run={"num_runs": 3, "progress": False}), quiet=True).state
    for run in (0, 2):
        np.testing.assert_array_equal(np.asarray(result.state.q[run]),
                                      np.asarray(clean.q[run]))
    lines = [json.loads(x) for x in (tmp_path / "drop" / "metrics.jsonl").read_text()
             .splitlines()]
    later = [r["run"] for line in lines if line["chunk"] > dropped["chunk"]
             for r in line["runs"]]
    assert 1 not in later
    from jaxmarl_lab.experiments.evaluate import evaluate

    evaluation = evaluate(tmp_path / "drop", episodes=2)  # the others only
    assert evaluation["num_runs"] == 2 and evaluation["dropped_runs"] == [1]
    # stopped after the drop and resumed: the run stays dropped, as it was
    cut = cfg.data["run"] | {"max_chunks": dropped["chunk"] + 1}
    cut_cfg = config("gridworld_cq_lambda.yaml", learner={"n_episodes": 3,
                                                          "steps_per_chunk": 200}, run=cut)
    train(cut_cfg, tmp_path / "cut", quiet=True, env_params=per_run)
    # as a checkpoint from before the list was kept: the rows with a NaN or inf are found
    shutil.copytree(tmp_path / "cut", tmp_path / "old")
    for path in (tmp_path / "old" / "checkpoints").glob("*/meta/metadata"):
        meta = json.loads(path.read_text())
        del meta["dropped"]
        path.write_text(json.dumps(meta))
    rest = config("gridworld_cq_lambda.yaml", learner={"n_episodes": 3, "steps_per_chunk": 200},
                  run=cut | {"max_chunks": None})
    resumed = train(rest, tmp_path / "cut", resume=True, quiet=True, env_params=per_run)
    assert resumed.summary["dropped_runs"] == result.summary["dropped_runs"]
    assert resumed.summary["num_runs"] == 2
    leaves_equal(jax.tree.map(lambda x: x[::2], resumed.state),
                 jax.tree.map(lambda x: x[::2], result.state))
    old = train(rest, tmp_path / "old", resume=True, quiet=True, env_params=per_run)
    assert [(d["run"], d["chunk"]) for d in old.summary["dropped_runs"]] == [(1, None)]
    leaves_equal(jax.tree.map(lambda x: x[::2], old.state),
                 jax.tree.map(lambda x: x[::2], result.state))


def test_tensorboard_events_are_written(tmp_path):
    cfg = config("gridworld_cq_lambda.yaml",
                 learner={"n_episodes": 2, "steps_per_chunk": 200},
                 run={"num_runs": 2, "progress": False, "tensorboard": True})
    train(cfg, tmp_path / "tb", quiet=True)
    events = list((tmp_path / "tb" / "tensorboard").glob("events.out.tfevents.*"))
    assert events and events[0].stat().st_size > 0


@pytest.mark.slow
def test_traced_hyperparameters_vary_per_run_inside_one_program(tiny_cfg):
    """A sweep is a vmap: runs with different gamma in one batch equal each run alone."""
    import jax.numpy as jnp

    from jaxmarl_lab.core.runner import run_keys

    env, params = tiny_cfg.build_env()
    learner = tiny_cfg.learner_spec.learner
    base = learner.hyper(tiny_cfg.learner_options, env.num_agents)
    gammas = jnp.array([0.9, 0.99])
    hypers = jax.vmap(lambda g: base.replace(gamma=g))(gammas)
    keys = run_keys(0, 2)
    init = jax.vmap(lambda k, h: learner.init(k, env, params, tiny_cfg.learner_options, h))
    chunk = jax.jit(jax.vmap(learner.train_chunk))
    batch = init(keys, hypers)
    for _ in range(3):
        batch, _ = chunk(batch)
    for i in range(2):
        alone = init(keys[i:i + 1], jax.tree.map(lambda x: x[i:i + 1], hypers))
        for _ in range(3):
            alone, _ = chunk(alone)
        np.testing.assert_array_equal(np.asarray(batch.q[i]), np.asarray(alone.q[0]))
    assert not np.array_equal(np.asarray(batch.q[0]), np.asarray(batch.q[1]))


def test_a_checkpoint_of_another_state_layout_is_a_one_sentence_error(tmp_path):
    import jax.numpy as jnp

    from jaxmarl_lab.core.errors import ConfigError

    mgr = checkpoint.manager(tmp_path / "checkpoints", 2)
    checkpoint.save(mgr, 1, {"q": jnp.zeros(3)}, {"chunk": 1})
    state, meta = checkpoint.restore(mgr, {"q": jnp.ones(3)})
    assert meta["chunk"] == 1 and float(state["q"].sum()) == 0.0
    with pytest.raises(ConfigError, match="another layout"):
        checkpoint.restore(mgr, {"q": jnp.ones(3), "returns": jnp.ones(2)})


@pytest.mark.parametrize("local", [False, True], ids=["orbax", "process-local npz"])
def test_a_checkpoint_whose_fields_were_renamed_is_refused_not_read_by_position(
        tmp_path, local):
    # the same leaves, shapes and order under other names (a learner's state whose fields
    # changed meaning): read by position they would land in the wrong fields
    import jax.numpy as jnp

    from jaxmarl_lab.core.errors import ConfigError

    directory = tmp_path / "checkpoints"
    mgr = (checkpoint.ProcessLocalManager(directory.absolute(), 2) if local
           else checkpoint.manager(directory, 2))
    checkpoint.save(mgr, 1, {"other": jnp.zeros(3), "q": jnp.ones(3)}, {"chunk": 1})
    state, _ = checkpoint.restore(mgr, {"other": jnp.ones(3), "q": jnp.zeros(3)})
    assert float(state["q"].sum()) == 3.0
    with pytest.raises(ConfigError, match="another layout"):
        checkpoint.restore(mgr, {"advisor": jnp.ones(3), "q": jnp.zeros(3)})
    # the same fields with other shapes (another process's share of the runs)
    with pytest.raises(ConfigError, match="another layout"):
        checkpoint.restore(mgr, {"other": jnp.ones(2), "q": jnp.zeros(2)})
