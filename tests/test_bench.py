"""``jaxmarl-lab bench``: the timing machinery, every env case beside its bare kernel, the
training cases' coverage, the targets' arithmetic and the JSON a run writes."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmarl_lab.core.registry import learner_spec, list_learners
from jaxmarl_lab.experiments import bench as B
from jaxmarl_lab.experiments import bench_kernels as K


def test_time_interleaved_chains_each_call_on_the_last_state():
    def fn(count, x):
        return count + 1, x * 1.0, jnp.sum(x)  # a trailing metric is waited for and dropped

    job = B.Job(fn, [(jnp.int32(0), jnp.ones(8))], units=8.0)
    compile_s, times = B.time_interleaved([job], repeats=3, min_seconds=0.0)
    assert compile_s[0] > 0 and len(times[0]) == 3 and all(t > 0 for t in times[0])
    # one warm-up call, then one call per round (min_seconds=0): four calls chained
    assert int(job.states[0][0]) == 4
    again = B.Job(fn, [(jnp.int32(0), jnp.ones(8))], 8.0, compiled=job.compiled)
    compile_s, _ = B.time_interleaved([again], repeats=1)
    assert compile_s == [0.0] and int(again.states[0][0]) == 2


def test_long_calls_are_timed_in_fewer_rounds(monkeypatch):
    """Calls over LONG_CALL_S get LONG_CALL_ROUNDS rounds (never more than asked for)."""
    fn = lambda c: (c + 1,)  # noqa: E731
    monkeypatch.setattr(B, "LONG_CALL_S", -1.0)  # every call counts as long
    _, times = B.time_interleaved([B.Job(fn, [(jnp.int32(0),)], 1.0)], repeats=5)
    assert len(times[0]) == B.LONG_CALL_ROUNDS == 3
    _, times = B.time_interleaved([B.Job(fn, [(jnp.int32(0),)], 1.0)], repeats=2)
    assert len(times[0]) == 2
    monkeypatch.setattr(B, "LONG_CALL_S", 1e9)
    _, times = B.time_interleaved([B.Job(fn, [(jnp.int32(0),)], 1.0)], repeats=5)
    assert len(times[0]) == 5


def test_every_group_of_a_job_is_called():
    fn = lambda c: (c + 1,)  # noqa: E731
    job = B.Job(fn, [(jnp.int32(0),), (jnp.int32(10),)], units=1.0)
    B.time_interleaved([job], repeats=2)
    assert [int(s[0]) for s in job.states] == [3, 13]


def test_rates_and_ratios():
    row = B.rate_entry("x", 100.0, "agent_steps", 1.0, [1.0, 2.0, 4.0])
    assert (row["agent_steps_per_s"], row["agent_steps_per_s_min"],
            row["agent_steps_per_s_max"]) == (50, 25, 100)
    # per round, rate(num) / rate(den) = time(den) / time(num); the median of 2, 1, 0.5
    assert B.ratio_of([1.0, 2.0, 4.0], [2.0, 2.0, 2.0]) == 1.0
    assert B.ratio_of([1.0, 1.0, 1.0], [3.0, 2.0, 5.0]) == 3.0
    assert B.steps_for(1) == 1000 and B.steps_for(16384) == 4 and B.steps_for(1024) == 64


def test_peak_rss_follows_an_allocation():
    before = B._start_entry()
    assert B.rss_mb() >= before - 1
    block = np.ones(300 * 2**20 // 8)  # 300 MB, touched
    peak = B.rss_mb()
    del block
    assert peak - before > 250


@pytest.mark.slow
@pytest.mark.parametrize("name", list(B.ENV_CASES))
def test_env_case_runs_beside_its_bare_kernel(name):
    row = B.bench_env(name, 4, repeats=2, steps=3)
    n = row["agents"]
    assert row["kind"] == "env" and row["batch"] == 4 and row["steps"] == 3
    assert row["agent_steps_per_s"] > 0 and row["bare_agent_steps_per_s"] > 0
    assert row["agent_steps_per_s_min"] <= row["agent_steps_per_s"] \
        <= row["agent_steps_per_s_max"]
    assert abs(row["env_steps_per_s"] - row["agent_steps_per_s"] / n) <= 1
    assert row["ratio"] > 0 and row["compile_s"] > 0 and row["bare_compile_s"] > 0
    assert row["peak_rss_mb"] >= row["rss_before_mb"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("make_rollout", [K.env_rollout, K.rollout])
def test_rollouts_advance_the_episodes(make_rollout):
    """Both layouts of predator_flocking move the robots and consume every step."""
    env, params = B.make_env({"id": "predator_flocking"})
    fn, args = make_rollout(env, params, 3, 5)
    world, total, key = jax.jit(fn)(*args)
    assert total.shape == (3,) and bool(jnp.all(jnp.isfinite(total)))
    assert not np.allclose(np.asarray(world.px), np.asarray(args[0].px))


def test_bare_kernels_keep_their_state_moving_and_finite():
    for fn, args in (K.flocking_bare_kernel(5, 3, 4), K.flocking_bare_kernel(5, 3, 4, 2),
                     K.gridworld_bare_kernel(2, 3, 50),
                     K.transport_bare_kernel(4, 2, 3, 4)):
        out = jax.jit(fn)(*args)[0]
        changed = [not np.array_equal(np.asarray(a), np.asarray(b))
                   for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(args[0]))
                   if not jax.dtypes.issubdtype(a.dtype, jax.dtypes.prng_key)]
        assert any(changed)
        assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(out)
                   if jnp.issubdtype(x.dtype, jnp.floating))


def test_nearest_flocking_step_is_the_all_pairs_step_over_the_chosen_neighbours():
    """With ``k >= n - 1`` the neighbour-limited step is the all-pairs one, robots at one
    point included; with ``k = 1`` on a line of three robots (0 m, 10 m, 25 m; r_a = 19.2
    m) the middle robot sees only its nearer neighbour (robot 0), so it moves as in a team
    of robots 0 and 1 alone, and the outer robots, whose one neighbour is robot 1, move as
    in the whole team. Compared as controls, (v' - v) / dt."""
    from jaxmarl_lab.dynamics import flocking as fl

    params = jax.tree.map(jnp.float32, fl.FlockingParams())

    def control(step, state, *k):
        new = step(state, params, *k)
        return np.stack([(np.asarray(new[i]) - np.asarray(state[i])) / 0.01 for i in (2, 3)])

    px, py, vx, vy = (jax.random.uniform(k, (9, 4), minval=-20, maxval=20)
                      for k in jax.random.split(jax.random.key(5), 4))
    px, py = px.at[3].set(px[2]), py.at[3].set(py[2])  # robots 2 and 3 at one point
    state = (px, py, vx, vy)
    every = control(K.bare_flocking_step, state)
    for k in (8, 12):  # n - 1, and more than n
        np.testing.assert_allclose(control(K.nearest_flocking_step, state, k), every,
                                   rtol=2e-4, atol=2e-3)
    same = (jnp.zeros((2, 1)), jnp.zeros((2, 1)), jnp.array([[1.0], [-1.0]]), jnp.zeros((2, 1)))
    np.testing.assert_allclose(control(K.nearest_flocking_step, same, 1),
                               control(K.bare_flocking_step, same), rtol=1e-5)
    line = (jnp.array([[0.0], [10.0], [25.0]]), jnp.zeros((3, 1)),
            jnp.array([[1.0], [-2.0], [0.5]]), jnp.array([[0.0], [1.0], [-1.0]]))
    one = control(K.nearest_flocking_step, line, 1)
    whole = control(K.bare_flocking_step, line)
    pair = control(K.bare_flocking_step, tuple(a[:2] for a in line))
    np.testing.assert_allclose(one[:, [0, 2]], whole[:, [0, 2]], rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(one[:, 1], pair[:, 1], rtol=1e-4, atol=1e-3)
    assert np.abs(one[:, 1] - whole[:, 1]).max() > 0.1  # the limit is no no-op here


def test_every_learner_has_a_training_case():
    """A new learner adds its entries to TRAIN_CASES; a deep one at 1 and 8 runs (DQN and
    DDQN at 64 too), and every deep learner's shipped config is timed training."""
    runs = {}
    for case in B.TRAIN_CASES.values():
        runs.setdefault(case.learner["id"], set()).add(case.runs)
    registered = list_learners()
    assert set(registered) <= set(runs), set(registered) - set(runs)
    deep = [lid for lid in registered
            if learner_spec(lid).learner.__class__.__module__.startswith(
                "jaxmarl_lab.learners.deep")]
    assert sorted(deep) == ["ddpg", "ddqn", "dqn", "td3"]
    assert all({1, 8} <= runs[lid] for lid in deep)
    assert all(64 in runs[lid] for lid in ("dqn", "ddqn"))
    assert {f"transport_{lid}.yaml" for lid in deep} == set(B.TRAINED_CONFIGS)


@pytest.mark.parametrize("name", list(B.TRAIN_CASES))
def test_training_cases_are_valid_configs(name):
    case = B.TRAIN_CASES[name]
    cfg = B.case_config(case)
    env, _ = cfg.build_env()
    assert B.learner_family(cfg.learner_spec.learner) in B.TRAIN_TARGETS
    assert env.num_agents >= 1 and cfg.run.num_runs == case.runs


def test_targets_decide_from_the_rows():
    rows = [{"kind": "env", "case": "predator_flocking, 15 robots", "batch": 4096,
             "ratio": 0.6, "peak_rss_mb": 900.0},
            {"kind": "env", "case": "predator_flocking, 15 robots", "batch": 64,
             "ratio": 0.1, "peak_rss_mb": 5000.0},
            {"kind": "train", "case": "a", "ratio": 0.2, "target": 0.3, "holds": False},
            {"kind": "config", "case": "b.yaml", "total_s": 12.0, "target": 30.0,
             "holds": True}]
    got = {t["target"]: (t["value"], t["holds"]) for t in B.targets(rows)}
    assert got == {"predator_flocking env / bare kernel at B=4096 >= 0.5": (0.6, True),
                   "predator_flocking B=4096 peak RSS < 1024 MB": (900.0, True),
                   "a: training / env-only >= 0.3": (0.2, False),
                   "b.yaml: compile < 30 s": (12.0, True)}


def test_run_bench_prints_and_writes_json(tmp_path, capsys):
    path = tmp_path / "new" / "bench.json"  # its directory is made
    B.run_bench(quick=True, json_path=str(path), only="matrix_game (climbing) iq")
    out = capsys.readouterr().out
    assert "matrix_game (climbing) iq train" in out and "target:" in out
    data = json.loads(path.read_text())
    (row,) = data["results"]
    assert row["kind"] == "train" and row["family"] == "tabular" and row["ratio"] > 0
    assert row["holds"] == (row["ratio"] >= 0.3)
    assert data["meta"]["quick"] is True and data["targets"][0]["value"] == row["ratio"]


def test_the_bench_turns_off_the_persistent_compilation_cache(tmp_path):
    """A compile read back from jax's cache would be timed as a compile: with the cache set
    (every program cached, however quick) the bench writes nothing there, a jit does."""
    import os
    import subprocess
    import sys

    from conftest import ROOT

    env = {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_COMPILATION_CACHE_DIR": str(tmp_path),
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}

    def run(code):
        proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env,
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
        return proc

    bench = run("from jaxmarl_lab.experiments import bench as B\n"
                "B.run_bench(quick=True, only='matrix_game (climbing) iq')")
    assert "persistent compilation cache (JAX_COMPILATION_CACHE_DIR) is off" in bench.stderr
    assert "matrix_game (climbing) iq train" in bench.stdout
    assert not any(tmp_path.iterdir())
    run("import jax\njax.jit(lambda x: x + 1)(1.0).block_until_ready()")
    assert any(tmp_path.iterdir())


def test_an_output_file_that_cannot_be_written_is_refused_before_the_bench(tmp_path,
                                                                          monkeypatch):
    from jaxmarl_lab.core.errors import ConfigError

    monkeypatch.setattr(B, "entries", lambda quick: pytest.fail("the bench ran"))
    (tmp_path / "file").write_text("")
    with pytest.raises(ConfigError, match=r"--json = '.*/file/b.json' is not allowed: its "
                                          r"directory cannot be made \(a file is in the way"):
        B.run_bench(quick=True, json_path=str(tmp_path / "file" / "b.json"))
    with pytest.raises(ConfigError, match=r"--scaling = .* is a directory; give a file name"):
        B.run_bench(quick=True, scaling=str(tmp_path))


def test_only_that_matches_nothing_is_an_error_listing_the_entries():
    from jaxmarl_lab.core.errors import ConfigError

    with pytest.raises(ConfigError, match=r"--only 'nosuch' matches no entry of --quick; the "
                                          r"entries are: gridworld, 2 robots"):
        B.run_bench(quick=True, only="nosuch")

def test_quick_entries_are_a_subset_of_the_full_run():
    quick = [name for name, _ in B.entries(quick=True)]
    full = [name for name, _ in B.entries(quick=False)]
    assert set(quick) < set(full)
    assert any("predator_flocking, 15 robots, B=4096" in n for n in quick)
    for b in B.BATCHES:
        assert any(n.startswith(f"predator_flocking, 15 robots, B={b}") for n in full)
    assert any(n.startswith("config ") for n in full)
    # the deep learners' shipped configs are timed training too, as train runs them
    shipped = {p.name for p in B.shipped_configs()}
    assert set(B.TRAINED_CONFIGS) <= shipped
    # ... and that entry times their compile (it builds and compiles the same chunk)
    assert {f"config {c} train" for c in B.TRAINED_CONFIGS} <= set(full) - set(quick)
    assert not {f"config {c}" for c in B.TRAINED_CONFIGS} & set(full)
    assert {f"config {p}" for p in shipped - set(B.TRAINED_CONFIGS)} <= set(full)
    # the deep learners at 1 run; their 8 and 64 runs are the scaling run's curve
    deep = [f"{n} train" for n in B.DEEP_TRAIN_CASES]
    assert [n for n in deep if n in full] == [n for n in deep if ", 1 run " in n]
    assert "transport dqn, 1 run train" in quick
    scaling = [n for n, _ in B.scaling_entries(quick=False)]
    assert [n for n in scaling if n.startswith("scaling runs: ")] == [
        f"scaling runs: {n}" for n in B.DEEP_TRAIN_CASES]


def test_team_cases_build_their_team_and_kernel():
    for env_id, teams in (("predator_flocking", B.FLOCK_TEAMS),
                          ("transport", B.TRANSPORT_TEAMS)):
        for n in teams:
            case = B.team_case(env_id, n)
            env, _ = B.make_env(case.env)
            assert env.num_agents == n
            fn, (state,) = case.kernel(2, 1)
            assert jax.tree.leaves(state)[0].shape[-1] == 2


def test_scaling_plot_and_table_from_rows(tmp_path):
    row = {"kind": "env", "case": "c", "batch": 64, "agents": 5, "agent_steps_per_s": 1000,
           "agent_steps_per_s_min": 900, "agent_steps_per_s_max": 1100,
           "bare_agent_steps_per_s": 2000, "ratio": 0.5}
    rows = [dict(row, curve="batch"), dict(row, batch=128, curve="batch"),
            dict(row, curve="team", env="predator_flocking"),
            dict(row, agents=15, curve="team", env="predator_flocking")]
    B.plot_scaling(rows, tmp_path / "s.png")
    assert (tmp_path / "s.png").read_bytes()[:4] == b"\x89PNG"
    table = B.scaling_markdown(rows).splitlines()
    assert len(table) == 6 and table[3] == ("| batch | c | 128 | 5 | 1,000 | 900 - 1,100 | "
                                            "2,000 | 0.50 |")
    trained = {"kind": "train", "curve": "runs", "learner": "dqn", "runs": 8, "agents": 4,
               "updates_per_s": 4000, "updates_per_s_min": 3000, "updates_per_s_max": 5000,
               "env_only_env_steps_per_s": 20000, "ratio": 0.05}
    B.plot_scaling(rows + [dict(trained, runs=1), trained], tmp_path / "r.png")
    from matplotlib.image import imread

    assert imread(tmp_path / "r.png").shape[1] > imread(tmp_path / "s.png").shape[1]  # a panel
    table = B.scaling_markdown(rows + [trained]).splitlines()
    assert len(table) == 10 and table[6] == "" and table[-1] == (
        "| dqn | 8 | 4,000 | 3,000 - 5,000 | 20,000 | 0.050 |")
    limited = dict(row, kind="kernel", curve="neighbours", agents=200, batch=256, ratio=0.5)
    table = B.scaling_markdown(rows + [limited, trained]).splitlines()
    assert table[6:9] == ["", "| robots | B | 6 nearest: agent-steps/s | spread | all pairs | "
                              "nearest / all pairs |", "|---|---|---|---|---|---|"]
    assert table[9] == "| 200 | 256 | 1,000 | 900 - 1,100 | 2,000 | 0.50 |"
    assert len(table) == 14 and table[10] == ""
    B.plot_scaling(rows + [limited, dict(limited, agents=15)], tmp_path / "n.png")
    assert (tmp_path / "n.png").read_bytes()[:4] == b"\x89PNG"
    names = [n for n, _ in B.scaling_entries(quick=False)]
    assert sum(n.startswith("scaling n: predator_flocking") for n in names) == 5
    assert sum(n.startswith("scaling n: transport") for n in names) == 5
    assert [n for n in names if n.startswith("scaling neighbours: ")] == [
        f"scaling neighbours: predator_flocking kernel, {n} robots" for n in B.NEIGHBOUR_TEAMS]
    assert B.NEIGHBOUR_TEAMS[-1] == 200  # the env's largest team


def test_the_neighbour_limit_entry_times_both_kernels():
    """One round: the ratio is the nearest kernel's rate over the all-pairs one's."""
    row = B.bench_neighbour_limit(15, 1, 0.0, 4)
    assert (row["curve"], row["agents"], row["batch"]) == ("neighbours", 15, B.SCALING_BATCH)
    assert row["compile_s"] > 0 and row["bare_compile_s"] > 0
    assert row["ratio"] == pytest.approx(
        row["agent_steps_per_s"] / row["bare_agent_steps_per_s"], rel=0.01, abs=2e-3)


@pytest.mark.slow
def test_a_learner_with_envs_per_run_is_counted_and_compared_at_runs_x_envs():
    """How a deep learner's entry is timed: a run steps num_envs episodes a step, so the
    chunk counts runs x num_envs env-steps and the env alone runs at that batch."""
    case = B.TrainCase(
        {"id": "transport", "num_agents": 2, "max_agents": 2, "action_type": "discrete"},
        {"id": "dqn", "n_episodes": 1000, "num_envs": 3, "buffer_size": 200, "batch_size": 8,
         "learning_starts": 1, "hidden": [8]}, runs=2, steps=5, grouped=False)
    row = B.bench_training("tiny dqn", 1, case=case)
    assert (row["runs"], row["envs"], row["agents"], row["family"]) == (2, 3, 2, "deep")
    assert "2 runs x 3 envs x 2" in row["name"] and row["target"] == 0.1
    assert row["updates_per_s"] > 0 and row["ratio"] > 0
    assert (2 * 3, 5) in {k[1:3] for k in B._ENV_ONLY}


@pytest.mark.slow
def test_a_config_file_is_timed_as_train_runs_it(tmp_path):
    """A shipped config's entry: its own runs, envs and chunk, in the runner's groups,
    against the env alone at runs x num_envs; held to its family's target."""
    path = tmp_path / "tiny_dqn.yaml"
    path.write_text(json.dumps({
        "experiment": "tiny", "env": {"id": "transport", "num_agents": 2, "max_agents": 2,
                                      "action_type": "discrete"},
        "learner": {"id": "dqn", "num_envs": 2, "steps_per_chunk": 5, "buffer_size": 200,
                    "batch_size": 8, "learning_starts": 1, "hidden": [8]},
        "run": {"num_runs": 2}}))
    compiled, row = B.bench_config_training(path, 1)
    # its compile, as bench_config times it: the states' build, then the chunk's compile
    assert (compiled["kind"], compiled["case"], compiled["group_size"]) == (
        "config", "tiny_dqn.yaml", row["group_size"])
    assert compiled["compile_s"] == row["compile_s"] > 0 and compiled["init_s"] > 0
    assert compiled["total_s"] == pytest.approx(compiled["init_s"] + compiled["compile_s"],
                                                abs=2e-3)
    assert compiled["holds"] == (compiled["total_s"] < 30)
    assert compiled["peak_rss_mb"] == row["peak_rss_mb"] and "init_s" not in row
    assert row["name"].startswith("tiny_dqn.yaml train, 2 runs x 2 envs x 2")
    assert (row["case"], row["kind"], row["family"], row["target"]) == (
        "tiny_dqn.yaml", "train", "deep", 0.1)
    assert row["updates_per_s"] > 0 and row["ratio"] > 0 and "holds" in row
    assert (2 * 2, 5) in {k[1:3] for k in B._ENV_ONLY}
    assert any(t["target"].startswith("tiny_dqn.yaml: training / env-only")
               for t in B.targets([row]))
