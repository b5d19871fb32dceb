"""Deep CTDE learners: their maths on hand-made batches, the buffer, the shared loop, resume."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmarl_lab.core.config import Resolved
from jaxmarl_lab.core.errors import ConfigError
from jaxmarl_lab.core.runner import init_states, load_run_config, train
from jaxmarl_lab.learners.deep import actor_critic, ctde, dqn, replay
from test_runner import leaves_equal

#: transport in a short arena at a 0.5 s control period: a run learns it in seconds
SMALL_TRANSPORT = {"id": "transport", "num_agents": 2, "max_agents": 2, "dt": 0.5,
                   "delta": 1.0, "max_steps": 300, "arena_length": 6.0, "arena_width": 4.0,
                   "start_x": [1.0, 1.5], "goal_x": [4.0, 4.5], "obstacle_x": [2.0, 3.5],
                   "gate_x": [2.0, 3.5]}


def small_config(algo: str, tmp_path=None, learner=None, run=None, env=None) -> Resolved:
    action = "discrete" if algo in ("dqn", "ddqn") else "continuous"
    return Resolved({
        "experiment": f"small_{algo}",
        "env": {**SMALL_TRANSPORT, "action_type": action, **(env or {})},
        "learner": {"id": algo, "steps_per_chunk": 50, "buffer_size": 5000, "batch_size": 32,
                    "learning_starts": 64, "n_episodes": 4, "num_envs": 2,
                    "hidden": [16, 16], **(learner or {})},
        "run": {"num_runs": 2, "progress": False, "checkpoint_every": 1,
                "out_dir": str(tmp_path / "runs") if tmp_path else "runs", **(run or {})},
    })


def hyper(**values):
    base = {k: 0.0 for k in ctde.Hyper.__dataclass_fields__}
    base.update(learning_rate=1e-3, gamma=0.5, reward_scale=1.0)
    base.update(values)
    return ctde.Hyper(**{k: jnp.float32(v) for k, v in base.items()})


# -- targets and losses ---------------------------------------------------------------------

def test_ddqn_target_uses_the_online_argmax_and_the_target_value():
    q_target = jnp.array([[1.0, 5.0, 3.0], [2.0, 0.0, 4.0]])
    q_online = jnp.array([[10.0, 0.0, 2.0], [0.0, 9.0, 1.0]])
    reward, gamma = jnp.array([1.0, -1.0]), 0.5
    terminal = jnp.array([False, False])
    np.testing.assert_allclose(
        dqn.td_targets(q_target, q_online, reward, terminal, gamma, double=True),
        [1 + 0.5 * 1.0, -1 + 0.5 * 0.0])  # online picks a0 and a1; the target values them
    np.testing.assert_allclose(
        dqn.td_targets(q_target, q_online, reward, terminal, gamma, double=False),
        [1 + 0.5 * 5.0, -1 + 0.5 * 4.0])  # DQN: the target's own max
    np.testing.assert_allclose(
        dqn.td_targets(q_target, q_online, reward, jnp.array([True, False]), gamma, True),
        [1.0, -1.0])  # a terminal transition does not bootstrap


def test_td_losses():
    q, y = jnp.array([0.0, 0.0]), jnp.array([0.5, 3.0])
    np.testing.assert_allclose(dqn.td_loss(q, y, "mse"), (0.125 + 4.5) / 2)
    np.testing.assert_allclose(dqn.td_loss(q, y, "huber"), (0.125 + 2.5) / 2)


def test_td3_target_takes_the_min_of_two_critics():
    q1, q2 = jnp.array([1.0, 5.0]), jnp.array([2.0, 3.0])
    y = actor_critic.critic_targets((q1, q2), jnp.array([0.0, 1.0]), jnp.array([False, True]),
                                    0.9)
    np.testing.assert_allclose(y, [0.9 * 1.0, 1.0])
    np.testing.assert_allclose(
        actor_critic.critic_targets((q1,), jnp.zeros(2), jnp.zeros(2, bool), 0.9), 0.9 * q1)
    np.testing.assert_allclose(  # the min is the second critic's where it is the lower one
        actor_critic.critic_targets((q1, q2), jnp.zeros(2), jnp.zeros(2, bool), 0.5),
        [0.5 * 1.0, 0.5 * 3.0])


def test_td3_target_noise_is_clipped_and_the_action_stays_in_bounds():
    a = jnp.array([[0.0, 0.09], [-0.05, 0.0]])
    big = hyper(target_noise=100.0, noise_clip=0.5)
    out = actor_critic.smoothed_target_action(a, jax.random.PRNGKey(0), big, bound=0.1)
    assert np.all(np.abs(np.asarray(out - a)) <= 0.05 + 1e-7)  # clip 0.5 x bound
    assert np.all(np.abs(np.asarray(out)) <= 0.1)
    assert np.all(np.abs(np.asarray(out - a)) > 0.0099)  # huge noise hits the clip
    none = actor_critic.smoothed_target_action(a, jax.random.PRNGKey(0), hyper(), 0.1)
    np.testing.assert_array_equal(none, a)  # DDPG: no smoothing


def test_td3_target_noise_sigma_is_a_share_of_the_action_bound():
    a = jnp.zeros((4000, 2))
    h = hyper(target_noise=0.2, noise_clip=100.0)  # the clip does not bite
    out = actor_critic.smoothed_target_action(a, jax.random.PRNGKey(0), h, bound=0.1)
    np.testing.assert_allclose(np.std(np.asarray(out)), 0.2 * 0.1, rtol=0.05)


def _actor_critic_parts(algo, **learner):
    cfg = small_config(algo, learner=learner, run={"num_runs": 1})
    env, _ = cfg.build_env()
    lrn = cfg.learner_spec.learner
    state = jax.tree.map(lambda x: x[0], init_states(cfg))
    k = jax.random.PRNGKey(1)
    batch = {"obs": jax.random.normal(k, (8, env.obs_size)),
             "action": jnp.clip(jax.random.normal(k, (8, 2)), -1, 1),
             "reward": jnp.linspace(-1, 1, 8), "next_obs": jax.random.normal(k, (8, env.obs_size)),
             "terminal": jnp.zeros(8, bool)}
    return lrn, state, batch


def _learn_parts(algo, **learner):
    """A learner's networks, static options and a batch, without a runner state."""
    cfg = small_config(algo, learner=learner)
    env, _ = cfg.build_env()
    lrn = cfg.learner_spec.learner
    static = lrn.make_static(cfg.learner_options)
    k0, k1, k2, k3 = jax.random.split(jax.random.PRNGKey(1), 4)
    params, _, opt_state = lrn.init_networks(k0, env, static, jnp.zeros(env.obs_size))
    target = params  # as the runner starts them
    discrete = algo in ("dqn", "ddqn")
    batch = {"obs": jax.random.normal(k1, (16, env.obs_size)),
             "action": jax.random.randint(k2, (16,), 0, env.action_space.n) if discrete
             else jnp.clip(jax.random.normal(k2, (16, 2)), -1, 1),
             "reward": jnp.linspace(-1, 1, 16),
             "next_obs": jax.random.normal(k3, (16, env.obs_size)),
             "terminal": jnp.arange(16) % 5 == 0}
    return env, lrn, static, params, target, opt_state, batch


@pytest.mark.parametrize("algo", ["dqn", "ddqn"])
def test_dqn_learn_bootstraps_from_the_target_network_and_scales_rewards(algo):
    """The loss of a learning step is huber(Q_online(o, a) - y) with y from the target
    network's values at o' (DDQN: at the online network's argmax), rewards times
    ``reward_scale``; the target network here differs from the online one."""
    env, lrn, static, params, _, opt_state, batch = _learn_parts(algo)
    target = jax.tree.map(lambda x: 1.5 * x + 0.01, params)
    h = hyper(gamma=0.9, reward_scale=3.0)
    *_, loss = lrn.learn(env, static, h, params, target, opt_state, batch,
                         jax.random.PRNGKey(2), jnp.int32(1))
    net = lrn.network(env, static)
    q_next_target = net.apply(target, batch["next_obs"])
    q_next_online = net.apply(params, batch["next_obs"])
    if algo == "ddqn":
        value = q_next_target[jnp.arange(16), jnp.argmax(q_next_online, -1)]
    else:
        value = q_next_target.max(-1)
    y = 3.0 * batch["reward"] + 0.9 * jnp.where(batch["terminal"], 0.0, value)
    q = net.apply(params, batch["obs"])[jnp.arange(16), batch["action"]]
    np.testing.assert_allclose(loss, dqn.td_loss(q, y, "huber"), rtol=1e-5)


def test_ddpg_actor_step_raises_the_critics_value_of_its_actions():
    env, lrn, static, params, target, opt_state, batch = _learn_parts("ddpg")
    new, *_ = lrn.learn(env, static, hyper(gamma=0.9), params, target, opt_state, batch,
                        jax.random.PRNGKey(2), jnp.int32(1))
    actor, critic = lrn.nets(env, static)
    x = batch["obs"]

    def value(pa):  # the updated critic's mean value of an actor's actions
        return float(critic.apply(new["critic"], x, actor.apply(pa, x)).mean())

    assert value(new["actor"]) > value(params["actor"])


@pytest.mark.parametrize("algo", ["ddpg", "td3"])
def test_the_actor_steps_on_the_critic_after_its_update(algo):
    """L_pi = -mean Q_1(o, actor(o)) is taken with the critic this learning step produced
    (Fujimoto et al.'s order, and DDPG's): the actor's Adam step equals one computed by hand
    from the new critic and differs from one from the critic before its step. A large
    learning rate moves the critic far enough for Adam's sign-like first step to tell."""
    env, lrn, static, params, target, opt_state, batch = _learn_parts(algo)
    h = hyper(gamma=0.9, learning_rate=0.5)
    new, *_ = lrn.learn(env, static, h, params, target, opt_state, batch,
                        jax.random.PRNGKey(2), jnp.int32(2))  # an actor step for TD3 too
    actor, critic = lrn.nets(env, static)
    x = ctde.features(env, batch["obs"])

    def actor_step(pc):
        def loss(pa):
            return -lrn.critic_values(static, critic, pc, x, actor.apply(pa, x))[0].mean()
        return ctde.adam_step(static, params["actor"], jax.grad(loss)(params["actor"]),
                              opt_state["actor"], 0.5)[0]

    def close(a, b):
        return all(np.allclose(u, v, rtol=1e-5, atol=1e-6)
                   for u, v in zip(jax.tree.leaves(a), jax.tree.leaves(b)))

    assert close(new["actor"], actor_step(new["critic"]))
    assert not close(new["actor"], actor_step(params["critic"]))


def test_td3_learn_trains_both_critics_on_the_min_target_and_delays_actor_and_targets():
    """The loss is the sum of both critics' MSE to y = r + gamma (1 - done) min_k Q'_k(o', a');
    with soft targets and policy_delay 2 the actor and the targets stay on an odd learning
    step and move on an even one, and both critics change on every step."""
    env, lrn, static, params, _, opt_state, batch = _learn_parts("td3", target_update="soft")
    target = jax.tree.map(lambda x: 1.5 * x + 0.01, params)
    h = hyper(gamma=0.9, tau=0.5)  # no target smoothing: a' = actor_target(o')
    actor, critic = lrn.nets(env, static)
    q1n, q2n = critic.apply(target["critic"], batch["next_obs"],
                            actor.apply(target["actor"], batch["next_obs"]))
    y = batch["reward"] + 0.9 * jnp.where(batch["terminal"], 0.0, jnp.minimum(q1n, q2n))
    q1, q2 = critic.apply(params["critic"], batch["obs"], batch["action"])
    changed = lambda a, b: not all(  # noqa: E731
        np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))
    learn = jax.jit(lambda u: lrn.learn(env, static, h, params, target, opt_state, batch,
                                        jax.random.PRNGKey(2), u))
    for updates, moves in ((1, False), (2, True)):
        new, moved, _, loss = learn(jnp.int32(updates))
        np.testing.assert_allclose(loss, ((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean(),
                                   rtol=1e-5)
        for k in ("q1", "q2"):
            assert changed(new["critic"]["params"][k], params["critic"]["params"][k]), k
        assert changed(new["actor"], params["actor"]) == moves, updates
        assert changed(moved, target) == moves, updates


@pytest.mark.slow
def test_td3_delays_the_actor_and_ddpg_does_not():
    for algo, moves_on_odd in (("td3", False), ("ddpg", True)):
        lrn, s, batch = _actor_critic_parts(algo, target_update="soft")

        @jax.jit
        def learn(updates, s=s, lrn=lrn, batch=batch):
            return lrn.learn(s.env, s.static, s.hyper, s.params, s.target_params, s.opt_state,
                             batch, jax.random.PRNGKey(2), updates)

        for updates, actor_moves in ((1, moves_on_odd), (2, True)):
            params, target, _, _ = learn(jnp.int32(updates))
            changed = lambda a, b: not all(  # noqa: E731
                np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))
            assert changed(params["critic"], s.params["critic"])
            assert changed(params["actor"], s.params["actor"]) == actor_moves, (algo, updates)
            assert changed(target, s.target_params) == actor_moves, (algo, updates)


def test_the_learning_steps_count_from_one_in_a_run():
    """``learn`` is told the 1-based number of the learning step it takes: with a hard copy
    every 2 steps the target stays through a run's first learning step and takes the
    online network at its second (0-based, the copy would come at the first)."""
    cfg = small_config("dqn", learner={"learning_starts": 1, "batch_size": 2,
                                       "target_every": 2}, run={"num_runs": 1})
    lrn = cfg.learner_spec.learner
    state = jax.tree.map(lambda x: x[0], init_states(cfg))
    step = jax.jit(lambda s: lrn.env_step(s)[0])
    first_target = state.target_params
    seen = {}
    while int(state.updates) < 2:
        state = step(state)
        seen[int(state.updates)] = state
    def same(a, b):
        return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))

    assert same(seen[1].target_params, first_target)
    assert not same(seen[1].params, first_target)
    assert same(seen[2].target_params, seen[2].params)


def test_hard_and_soft_target_updates():
    cfg = small_config("dqn", learner={"target_every": 3})
    static = cfg.learner_spec.learner.make_static(cfg.learner_options)
    t, p = {"w": jnp.zeros(2)}, {"w": jnp.ones(2)}
    copied = [float(ctde.update_target(static, hyper(), t, p, jnp.int32(u))["w"][0])
              for u in range(1, 8)]
    assert copied == [0, 0, 1, 0, 0, 1, 0]  # every 3rd learning step
    soft = dataclasses.replace(static, target_update="soft")
    out = ctde.update_target(soft, hyper(tau=0.1), t, p, jnp.int32(1))
    np.testing.assert_allclose(out["w"], 0.1)


def test_epsilon_decreases_linearly_to_its_floor():
    h = hyper(epsilon_start=1.0, epsilon_decay=1e-6, epsilon_min=0.01)
    np.testing.assert_allclose([dqn.epsilon(h, s) for s in (0, 500_000, 990_000, 5_000_000)],
                               [1.0, 0.5, 0.01, 0.01], atol=1e-6)


def test_dqn_explores_with_probability_epsilon():
    env, lrn, static, params, *_ = _learn_parts("dqn")
    x = jax.random.normal(jax.random.PRNGKey(3), (2000, env.obs_size))
    greedy = lrn.greedy(env, static, params, x)
    n = env.action_space.n
    for eps, share_greedy in ((0.0, 1.0), (1.0, 1.0 / n), (0.5, 0.5 + 0.5 / n)):
        h = hyper(epsilon_start=eps, epsilon_min=eps)
        a = lrn.explore(env, static, h, params, x, jax.random.PRNGKey(4), jnp.int32(0))
        assert abs(float((a == greedy).mean()) - share_greedy) < 0.05, eps


# -- replay -----------------------------------------------------------------------------------

def test_replay_stores_only_valid_items_in_order_and_wraps():
    buf = replay.init(5, {"x": jnp.int32(0)})
    buf = replay.add(buf, {"x": jnp.arange(4)}, jnp.array([True, False, True, True]))
    assert int(buf.size) == 3 and int(buf.position) == 3
    np.testing.assert_array_equal(buf.data["x"][:3], [0, 2, 3])
    buf = replay.add(buf, {"x": jnp.arange(10, 14)}, jnp.ones(4, bool))
    assert int(buf.size) == 5 and int(buf.position) == 2  # 7 stored, the 2 oldest overwritten
    np.testing.assert_array_equal(buf.data["x"], [12, 13, 3, 10, 11])


def test_replay_samples_have_batch_shapes_and_come_from_the_stored_items():
    example = {"obs": jnp.zeros(3), "action": jnp.int32(0), "terminal": jnp.bool_(False)}
    buf = replay.init(100, example)
    items = {"obs": jnp.arange(30.0).reshape(10, 3), "action": jnp.arange(10),
             "terminal": jnp.arange(10) % 2 == 0}
    buf = replay.add(buf, items, jnp.ones(10, bool))
    batch = replay.sample(buf, jax.random.PRNGKey(0), 64)
    assert batch["obs"].shape == (64, 3) and batch["action"].shape == (64,)
    assert batch["terminal"].dtype == jnp.bool_
    assert set(np.asarray(batch["action"]).tolist()) <= set(range(10))  # never an empty slot
    np.testing.assert_array_equal(batch["obs"][:, 0], 3.0 * batch["action"])



def test_replay_invalid_items_touch_no_slot_and_sampling_draws_every_stored_item_only():
    buf = replay.init(5, {"x": jnp.int32(0)})
    buf = replay.add(buf, {"x": jnp.arange(1, 5)}, jnp.array([True, False, True, True]))
    # 1, 3, 4 packed into slots 0-2; the invalid 2 is dropped, slots 3 and 4 stay 0
    np.testing.assert_array_equal(buf.data["x"], [1, 3, 4, 0, 0])
    drawn = set(np.asarray(replay.sample(buf, jax.random.PRNGKey(1), 256)["x"]).tolist())
    assert drawn == {1, 3, 4}  # the newest (4) included, the empty slots (0) never
    full = replay.add(buf, {"x": jnp.arange(5, 7)}, jnp.ones(2, bool))  # [1, 3, 4, 5, 6]
    drawn = set(np.asarray(replay.sample(full, jax.random.PRNGKey(2), 256)["x"]).tolist())
    assert drawn == {1, 3, 4, 5, 6}


# -- the shared loop --------------------------------------------------------------------------

@pytest.mark.slow
def test_every_robot_in_use_stores_its_transitions_and_a_failed_one_ends_its_episode():
    # 3 robots in 5 slots, 2 envs; robots may fail, all at step 1 (they act in step 0 only)
    cfg = small_config("dqn", env={"num_agents": 3, "max_agents": 5, "failure_fraction": 1.0,
                                   "failure_horizon": 1},
                       learner={"num_envs": 2, "learning_starts": 10_000})
    env, params = cfg.build_env()
    lrn = cfg.learner_spec.learner
    for seed in range(40):  # a seed where some but not all robots of env 0 fail
        s = lrn.init(jax.random.PRNGKey(seed), env, params, cfg.learner_options)
        failing = np.asarray(s.env_state.fail_time == 1)[:, :3]
        if failing[0].any() and not failing[0].all():
            break
    step = jax.jit(lrn.env_step)
    s2, _ = step(s)
    assert int(s2.buffer.size) == 2 * 3  # 2 envs x 3 robots in use; the 2 spare slots do not
    np.testing.assert_array_equal(np.asarray(s2.buffer.data["obs"][:6]),
                                  np.asarray(s.obs[:, :3]).reshape(6, -1))
    # a robot that detached ends its own episode: terminal; the others bootstrap
    np.testing.assert_array_equal(np.asarray(s2.buffer.data["terminal"][:6]),
                                  failing.reshape(-1))
    working = ~failing.reshape(-1)
    np.testing.assert_array_equal(np.asarray(s2.buffer.data["next_obs"][:6])[working],
                                  np.asarray(s2.obs[:, :3]).reshape(6, -1)[working])
    s3, _ = step(s2)
    assert int(s3.buffer.size) == 6 + int(working.sum())  # the failed ones store no more
    assert int(s3.updates) == 0  # below learning_starts


def test_deep_learners_refuse_the_wrong_action_space():
    with pytest.raises(ConfigError, match="needs discrete actions"):
        init_states(small_config("dqn", env={"action_type": "continuous"}))
    with pytest.raises(ConfigError, match="needs continuous actions"):
        init_states(small_config("td3", env={"action_type": "discrete"}))
    with pytest.raises(ConfigError, match="buffer_size"):
        small_config("dqn", learner={"buffer_size": 3, "num_envs": 2})


@pytest.mark.slow
def test_a_run_stops_changing_at_n_episodes():
    cfg = small_config("dqn", learner={"n_episodes": 2, "steps_per_chunk": 400},
                       env={"max_steps": 40})
    state = train(cfg, quiet=True).state
    assert np.all(np.asarray(state.episodes) == 2)  # not more, though the chunk went on
    assert np.all(np.asarray(state.buffer.size) < 400 * 2 * 2)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["dqn", "td3"])  # ddqn and ddpg: the same state, flags
def test_resume_of_a_deep_run_equals_the_uninterrupted_run(algo, tmp_path):
    env, learner = {"max_steps": 30}, {"n_episodes": 8, "steps_per_chunk": 20}
    full = train(small_config(algo, tmp_path, env=env, learner=learner), quiet=True)
    assert full.chunks > 3
    cut_cfg = small_config(algo, tmp_path, env=env, learner=learner,
                           run={"max_chunks": 2, "name": "cut"})
    first = train(cut_cfg, tmp_path / "cut", quiet=True)
    assert first.chunks == 2 and not first.summary["finished"]
    cfg = load_run_config(tmp_path / "cut", ["run.max_chunks=null"])
    resumed = train(cfg, tmp_path / "cut", resume=True, quiet=True)
    assert resumed.summary["finished"] and resumed.chunks == full.chunks
    leaves_equal(full.state, resumed.state)
    # success, return and loss per chunk, from metrics.jsonl
    assert (tmp_path / "cut" / "figures" / "learning_curve.png").stat().st_size > 10_000


@pytest.mark.slow
def test_evaluate_a_deep_model_with_another_team_size(tmp_path, capsys):
    from jaxmarl_lab.cli import main

    cfg = small_config("dqn", tmp_path, env={"max_steps": 30},
                       learner={"n_episodes": 8, "steps_per_chunk": 20}, run={"name": "ev"})
    train(cfg, tmp_path / "ev", quiet=True)
    assert main(["evaluate", str(tmp_path / "ev"), "--episodes", "6"]) == 0
    # the shared network drives 3 robots in 4 slots, though it was trained with 2 in 2
    assert main(["evaluate", str(tmp_path / "ev"), "--episodes", "6", "max_agents=4",
                 "num_agents=3", "--max-steps", "20"]) == 0
    import json

    summary = json.loads((tmp_path / "ev" / "summary.json").read_text())
    assert set(summary["evaluations"]) == {"default", "max_agents=4,max_steps=20,num_agents=3"}
    three = summary["evaluations"]["max_agents=4,max_steps=20,num_agents=3"]
    assert [a["agent"] for a in three["agents"]] == [0, 1, 2] and three["max_steps"] == 20
    team = three["team"]
    assert 0 <= team["success_ci95"][0] <= team["success_rate"] <= team["success_ci95"][1]
    assert len(team["per_run_success_rate"]) == 2
    assert main(["evaluate", str(tmp_path / "ev"), "id=gridworld"]) == 2
    assert main(["evaluate", str(tmp_path / "ev"), "num_agentz=3"]) == 2
    capsys.readouterr()
    for change in ("num_rays=12", "action_type=continuous"):  # not what the network takes
        assert main(["evaluate", str(tmp_path / "ev"), change]) == 2
        assert "they change what a robot observes or does" in capsys.readouterr().err


def test_a_tabular_run_refuses_env_overrides_that_change_its_team(tiny_cfg, tmp_path):
    from jaxmarl_lab.cli import main

    train(tiny_cfg, tmp_path / "grid", quiet=True)
    assert main(["evaluate", str(tmp_path / "grid"), "num_agents=3"]) == 2



def test_team_summary_counts_an_episode_won_when_any_robot_reached_the_goal():
    from jaxmarl_lab.experiments.evaluate import team_summary
    from jaxmarl_lab.metrics.stats import wilson_interval

    # [runs 2, episodes 2, agents 3]; agent 2 takes part nowhere (its 99 steps and 9s count
    # for nothing)
    success = np.array([[[0, 1, 0], [0, 0, 0]], [[1, 1, 0], [1, 0, 0]]], bool)
    steps = np.array([[[30, 12, 99], [40, 40, 99]], [[8, 10, 99], [20, 25, 99]]])
    ret = np.array([[[0, 2, 9], [-1, -1, 9]], [[3, 3, 9], [1, 1, 9]]], float)
    took_part = np.broadcast_to(np.array([True, True, False]), success.shape)
    team = team_summary(success, steps, ret, took_part)
    assert team["success_rate"] == 0.75  # 3 of 4 episodes: run 0's first, both of run 1's
    assert team["success_ci95"] == list(wilson_interval(3.0, 4))  # over all 4 episodes
    assert team["per_run_success_rate"] == [0.5, 1.0]
    # won episodes' lengths (the longest robot taking part): 30, 10, 25
    assert team["mean_steps_to_goal"] == pytest.approx(65 / 3)
    # per episode the mean over robots taking part: 1, -1, 3, 1
    assert team["mean_return"] == pytest.approx(1.0)
    lost = team_summary(np.zeros_like(success), steps, ret, took_part)
    assert lost["success_rate"] == 0.0 and lost["mean_steps_to_goal"] is None


def test_evaluate_scores_each_agent_over_the_episodes_it_took_part_in(tiny_cfg, monkeypatch,
                                                                       tmp_path):
    """evaluate's per-agent maths on fixed rollouts (no training: the run's config,
    checkpoint and rollouts are stand-ins)."""
    from types import SimpleNamespace

    from jaxmarl_lab.experiments import evaluate as E
    from jaxmarl_lab.metrics.stats import wilson_interval

    cfg = Resolved(tiny_cfg.data | {"run": tiny_cfg.data["run"] | {"num_runs": 4}})
    # [runs 4, episodes 2, agents 2]; agent 1 never takes part; agent 0 sits out run 2's
    # second episode (its return 7 there is not counted) and all of run 3
    success = np.zeros((4, 2, 2), bool)
    success[:, :, 0] = [[1, 1], [1, 0], [1, 0], [0, 0]]
    steps = np.zeros((4, 2, 2), np.int32)
    steps[:, :, 0] = [[4, 6], [10, 50], [50, 99], [3, 3]]
    ret = np.zeros((4, 2, 2), np.float32)
    ret[:, :, 0] = [[1, 1], [1, 0], [0, 7], [5, 5]]
    active = np.zeros((4, 2, 2), bool)
    active[:, :, 0] = [[1, 1], [1, 1], [1, 0], [0, 0]]
    tables = tuple(jnp.asarray(x) for x in (success, steps, ret, active))

    def rollout(learner, state, env, params, key, episodes, max_steps):
        return tuple(x[state["run"]] for x in tables)

    written = {}
    monkeypatch.setattr(E, "load_run_config", lambda run_dir: cfg)
    monkeypatch.setattr(E, "init_states", lambda cfg: {"run": jnp.arange(4)})
    monkeypatch.setattr(E, "checkpoint", SimpleNamespace(
        manager=lambda *a: None, restore=lambda mgr, like: (like, {"chunk": 1})))
    monkeypatch.setattr(E, "read_summary", lambda run_dir: {})
    monkeypatch.setattr(E, "write_summary", lambda run_dir, u: written.update(u))
    monkeypatch.setattr(E, "rollout_greedy", rollout)
    ev = E.evaluate(tmp_path, episodes=2)
    assert written["evaluation"] == ev and ev["num_runs"] == 4
    (agent,) = ev["agents"]  # agent 1 took part in no episode: left out
    assert agent["agent"] == 0
    assert agent["success_rate"] == pytest.approx(4 / 5)  # 4 of its 5 episodes
    assert agent["mean_steps_to_goal"] == pytest.approx(70 / 4)  # the won ones: 4, 6, 10, 50
    assert agent["mean_return"] == pytest.approx(3 / 5)  # 1, 1, 1, 0, 0
    # over the 3 runs it took part in, each run's share of the episodes it took part in:
    # 1, 0.5 and 1 (run 2: 1 of 1, not 1 of 2), 2.5 "successes" of 3
    assert agent["success_ci95_over_runs"] == list(wilson_interval(2.5, 3))


@pytest.mark.slow
def test_greedy_selection_keeps_the_network_that_scored_best_on_fixed_episodes(tmp_path):
    cfg = small_config("dqn", tmp_path, env={"max_steps": 30},
                       learner={"n_episodes": 12, "steps_per_chunk": 15, "select_by": "greedy",
                                "eval_episodes": 3})
    learner = cfg.learner_spec.learner
    result = train(cfg, tmp_path / "greedy", quiet=True)
    state = jax.tree.map(lambda x: x[0], result.state)  # run 0
    rescored = learner.greedy_score(state.replace(params=state.best_params))  # dqn: acting
    # the kept network scores what it scored when it was kept (fixed episodes, greedy)
    np.testing.assert_allclose(rescored, state.best_score, atol=1e-6)
    # and at least what the last network scores (it was compared after the last chunk)
    assert learner.greedy_score(state) <= state.best_score + 1e-7
    assert 0 <= float(state.best_score) <= 1.001 and int(state.best_episode) > 0
    assert result.summary["best_model_selected_by"] == "greedy"
    assert result.summary["best_window_success_rate"][0] == round(float(state.best_score), 4)


def test_selection_score_counts_team_episodes_or_each_agents_own():
    # 2 episodes x 2 robots, time limit 10; robot 1 never arrives, robot 0 in 2 and 6 steps
    success = jnp.array([[True, False], [True, False]])
    steps = jnp.array([[2, 10], [6, 10]])
    took_part = jnp.ones((2, 2), bool)
    # a team episode succeeds with either robot and lasts until the last robot stops
    team = ctde.selection_score(success, steps, took_part, 10, per_agent=False)
    np.testing.assert_allclose(team, 1.0 + 1e-3 * 0.0, atol=1e-7)
    # per-agent resets: four agent-episodes, two of them successes (8 + 4 steps left of 40)
    own = ctde.selection_score(success, steps, took_part, 10, per_agent=True)
    np.testing.assert_allclose(own, (2 + 1e-3 * (0.8 + 0.4)) / 4, atol=1e-7)
    # a robot that took no part in an episode is not counted
    part = jnp.array([[True, False], [True, True]])
    np.testing.assert_allclose(ctde.selection_score(success, steps, part, 10, per_agent=True),
                               (2 + 1e-3 * 1.2) / 3, atol=1e-7)


def test_greedy_selection_needs_a_time_limit(tmp_path):
    cfg = Resolved({"experiment": "x", "env": {"id": "predator_flocking"},
                    "learner": {"id": "dqn", "select_by": "greedy", "n_episodes": 2},
                    "run": {"num_runs": 1, "progress": False, "out_dir": str(tmp_path)}})
    with pytest.raises(ConfigError, match="select_by"):
        init_states(cfg)


@pytest.mark.parametrize("env", [
    {"id": "gridworld", "num_agents": 2, "max_steps": 50},  # discrete observations: one-hot
    {"id": "matrix_game", "game": "climbing"},
    {"id": "coordination_grid", "max_steps": 20},
    {"id": "bag_shaking"},
    {"id": "predator_flocking"},
], ids=lambda env: env["id"])
@pytest.mark.slow
def test_ddqn_trains_on_every_env_with_discrete_actions(env, tmp_path):
    cfg = Resolved({
        "experiment": "other", "env": env,
        "learner": {"id": "ddqn", "n_episodes": 6, "steps_per_chunk": 20, "hidden": [8],
                    "buffer_size": 500, "batch_size": 8, "learning_starts": 8},
        "run": {"num_runs": 2, "progress": False, "out_dir": str(tmp_path),
                "checkpoint_every": 100}})
    result = train(cfg, tmp_path / env["id"], quiet=True)
    assert result.summary["episodes"] == [6, 6]
    assert min(result.summary["learning_steps"]) > 0
    assert result.summary["best_model_selected_by"] == "training"
    assert all(np.isfinite(x).all() for x in jax.tree.leaves(result.state.params))
