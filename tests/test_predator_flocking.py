"""The predator-avoidance env (paper 000, Sec. IV): states, rewards, the hold rule, safe
places, masks, bad inputs, and the batch-last path against vmap."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmarl_lab.core.errors import ConfigError
from jaxmarl_lab.core.registry import make
from jaxmarl_lab.envs.predator_flocking import SAFE_ANGLES_DEG, multiset_codes


def small(**overrides):
    options = dict(max_agents=4, max_predators=1, n_predators=1, max_obstacles=0,
                   n_obstacles=0, max_steps=40, attack_step=0)
    return make("predator_flocking", **{**options, **overrides})


def jitted_step(env):
    return jax.jit(env.step)


def crafted(env, params):
    """Robots at (0,0), (10,0), (0,10), (100,100); the predator at (50, 0), visible."""
    _, state = env.reset(jax.random.key(0), params)
    state = state.replace(px=jnp.array([0.0, 10.0, 0.0, 100.0]),
                          py=jnp.array([0.0, 0.0, 10.0, 100.0]),
                          qx=jnp.array([50.0]), qy=jnp.array([0.0]))
    return jax.jit(env._observe)(state, params)


def test_multiset_codes_are_order_free_and_complete():
    table = multiset_codes(2)
    assert table.max() + 1 == math.comb(2 + 4, 4) == 15
    assert [table[1, 0, 0, 0], table[0, 1, 0, 0], table[0, 0, 1, 0], table[0, 0, 0, 1]] == \
        [1, 2, 3, 4]  # E, W, S, N as the paper numbers them
    used = [table[c] for c in np.ndindex(table.shape) if sum(c) <= 2]
    assert sorted(used) == list(range(15))


def test_state_encoding_by_hand():
    env, params = small()
    state = crafted(env, params)
    # robots 0-2 see the predator (<= R2 = 80) to their east and have 2 neighbours each;
    # robot 3 is alone and 112 away: [0, 0] -> code 0
    width = env.neighbour_cap + 1  # 4
    np.testing.assert_array_equal(np.asarray(state.obs), [1 * width + 2] * 3 + [0])
    assert env.num_states == 5 * width
    # the other sides: west (code 2), south (3, y below), north (4), by the larger of |dx|, |dy|
    for (qx, qy), code in (((-50.0, 0.0), 2), ((0.0, -50.0), 3), ((0.0, 50.0), 4)):
        seen = jax.jit(env._observe)(state.replace(qx=jnp.array([qx]), qy=jnp.array([qy])),
                                     params)
        np.testing.assert_array_equal(np.asarray(seen.obs), [code * width + 2] * 3 + [0])


def test_the_predator_strikes_at_the_prey_centre_at_its_speed_or_patrols_to_the_rally():
    env, params = small()
    state = crafted(env, params)  # prey centre (27.5, 27.5); a prey within R_p = 150
    moved = jax.jit(env._move_predators)(state, params)
    hx, hy = 27.5 - 50.0, 27.5 - 0.0
    vx, vy = 30.0 * hx / math.hypot(hx, hy), 30.0 * hy / math.hypot(hx, hy)
    np.testing.assert_allclose([moved.qvx[0], moved.qvy[0]], [vx, vy], rtol=1e-5)
    np.testing.assert_allclose([moved.qx[0], moved.qy[0]], [50 + 0.01 * vx, 0.01 * vy],
                               rtol=1e-5)
    # no prey within R_p = 30 (the nearest is 40 away): it heads for the rally point (250, 0)
    far = jax.jit(env._move_predators)(state, params.replace(prey_detection=jnp.float32(30.0)))
    np.testing.assert_allclose([far.qvx[0], far.qvy[0]], [30.0, 0.0], atol=1e-4)


def test_an_inactive_robot_beside_the_predator_is_neither_struck_at_nor_sees_it():
    """Robot 3 off (not in use) 10 from the predator, the active ones 40-60 away: with
    R_p = 30 the predator still patrols to the rally point, and with R2 = 30 nobody sees it
    (no safe places). An inactive robot exerts and senses nothing."""
    env, params = small()
    state = crafted(env, params).replace(px=jnp.array([0.0, 10.0, 0.0, 60.0]),
                                         py=jnp.array([0.0, 0.0, 10.0, 0.0]),
                                         active=jnp.array([True, True, True, False]))
    far = jax.jit(env._move_predators)(state, params.replace(prey_detection=jnp.float32(30.0)))
    np.testing.assert_allclose([far.qvx[0], far.qvy[0]], [30.0, 0.0], atol=1e-4)
    unseen = env._safe_places(state, params.replace(predator_detection=jnp.float32(30.0)))
    assert int(unseen.seen) == 0
    seen = env._safe_places(state.replace(active=jnp.ones(4, bool)),
                            params.replace(predator_detection=jnp.float32(30.0)))
    assert int(seen.seen) == 1  # the same robot, in use, sees it


def test_reward_is_capped_neighbour_count():
    env, params = make("predator_flocking", max_agents=9, n_obstacles=0, n_predators=0,
                       max_steps=5, attack_step=4)
    _, state = env.reset(jax.random.key(0), params)
    # a 3x3 grid 10 apart: the centre has 8 neighbours within r_a = 19.2, corners 3
    gx, gy = np.meshgrid(np.arange(3) * 10.0, np.arange(3) * 10.0)
    state = state.replace(px=jnp.asarray(gx.ravel()), py=jnp.asarray(gy.ravel()))
    state = jax.jit(env._observe)(state, params)
    _, _, reward, _, info = jitted_step(env)(None, state, jnp.zeros(9, jnp.int32), params)
    counts = np.asarray(info["adjacency"]).sum(1)
    np.testing.assert_array_equal(np.asarray(reward), np.minimum(counts, 6))
    assert counts.max() == 8 and float(reward.max()) == 6.0


def test_safe_places_follow_the_predator_heading():
    env, params = small()
    state = crafted(env, params).replace(qvx=jnp.array([-30.0]), qvy=jnp.array([0.0]))
    state = env._safe_places(state, params)
    assert int(state.seen) == 1
    cx, cy = env.network_centre(state)
    angles = np.degrees(np.arctan2(np.asarray(state.safe_y - cy), np.asarray(state.safe_x - cx)))
    # heading west (180 degrees), turned by the fixed angles
    expected = [(180 + a + 180) % 360 - 180 for a in SAFE_ANGLES_DEG]
    np.testing.assert_allclose(np.sort(angles), np.sort(expected), atol=1e-3)
    dist = np.hypot(np.asarray(state.safe_x - cx), np.asarray(state.safe_y - cy))
    np.testing.assert_allclose(dist, float(params.safe_distance), rtol=1e-5)


def test_hold_rule_keeps_an_action_until_the_state_changes():
    env, params = small(predator_speed=0.0)
    state = crafted(env, params)
    obs, state, _, _, info = jitted_step(env)(None, state, jnp.array([1, 2, 3, 0]), params)
    first = np.asarray(info["action"])
    np.testing.assert_array_equal(first, [1, 2, 3, 0])  # safe places appear: all decide
    changed = np.asarray(obs) != np.asarray(state.decided_in)
    _, state2, _, _, info = jitted_step(env)(None, state, jnp.array([0, 0, 0, 3]), params)
    applied = np.asarray(info["action"])
    np.testing.assert_array_equal(applied[~changed], first[~changed])
    np.testing.assert_array_equal(applied[changed], np.array([0, 0, 0, 3])[changed])


def test_only_robots_that_may_decide_take_a_proposal():
    """``may_decide`` (known before a step) covers every robot whose proposal the step takes:
    proposals that differ only elsewhere give the same next world. Before the predators
    appear nobody may decide; once safe places exist, exactly the robots that moved."""
    env, params = small(max_agents=6, attack_step=5, max_steps=60)
    _, state = env.reset(jax.random.key(3), params)
    step, may = jitted_step(env), jax.jit(env.may_decide)
    key = jax.random.key(4)
    seen_decisions = 0
    for t in range(60):
        key, k1, k2 = jax.random.split(key, 3)
        a = jax.random.randint(k1, (6,), 0, 4)
        b = jax.random.randint(k2, (6,), 0, 4)
        m = may(state, params)
        if t < 5:
            assert not np.asarray(m).any()
        if int(state.seen) > 0:  # places exist: may_decide is exactly "moved"
            np.testing.assert_array_equal(
                np.asarray(m), np.asarray(state.active & (state.obs != state.decided_in)))
        _, next_a, *_ = step(None, state, a, params)
        _, next_b, *_ = step(None, state, jnp.where(m, a, b), params)
        for x, y in zip(jax.tree.leaves(next_a), jax.tree.leaves(next_b)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        seen_decisions += int(m.sum())
        state = next_a
    assert seen_decisions > 0


def test_actions_are_clipped_and_shapes_checked():
    env, params = small(predator_speed=0.0)
    state = crafted(env, params)
    _, _, _, _, info = jitted_step(env)(None, state, jnp.array([7, -3, 2, 1]), params)
    np.testing.assert_array_equal(np.asarray(info["action"]), [3, 0, 2, 1])
    with pytest.raises(ValueError, match="shape"):
        jitted_step(env)(None, state, jnp.zeros(3, jnp.int32), params)


def test_bad_team_sizes_are_config_errors():
    with pytest.raises(ConfigError, match="n_active"):
        make("predator_flocking", max_agents=5, n_active=6)
    with pytest.raises(ConfigError, match="attack_step"):
        make("predator_flocking", max_steps=100, attack_step=100)
    with pytest.raises(ConfigError, match="obstacle_radius"):  # it would switch eq. 4 off
        make("predator_flocking", obstacle_radius=[-10.0, -5.0])


def test_inactive_robots_do_not_move_observe_or_earn():
    env, params = make("predator_flocking", max_agents=6, n_active=4, n_obstacles=0,
                       max_steps=30, attack_step=0)
    obs, state = env.reset(jax.random.key(1), params)
    start = (np.asarray(state.px[4:]), np.asarray(state.py[4:]))
    step = jax.jit(env.step)
    for _ in range(20):
        obs, state, reward, _, info = step(None, state, jnp.zeros(6, jnp.int32), params)
        assert not np.asarray(info["adjacency"])[4:].any()
        assert not np.asarray(info["adjacency"])[:, 4:].any()
        assert (np.asarray(reward)[4:] == 0).all() and (np.asarray(obs)[4:] == 0).all()
    np.testing.assert_array_equal(np.asarray(state.px[4:]), start[0])
    np.testing.assert_array_equal(np.asarray(state.py[4:]), start[1])


def test_predators_appear_at_the_attack_step():
    env, params = make("predator_flocking", max_agents=5, n_obstacles=0, max_steps=60,
                       attack_step=30, predator_speed=50.0)
    _, state = env.reset(jax.random.key(2), params)
    q0 = np.asarray(state.qx)
    step = jax.jit(env.step)
    for t in range(60):
        _, state, _, _, _ = step(None, state, jnp.zeros(5, jnp.int32), params)
        moved = not np.allclose(np.asarray(state.qx), q0)
        assert moved == (t >= 30)


@pytest.mark.slow
def test_batch_last_path_equals_vmap():
    """Each episode draws from its own key, so the batch-last call (keys [B], every leaf's
    batch axis last) reproduces the vmapped per-episode one."""
    env, params = make("predator_flocking", max_agents=6, n_obstacles=2, max_steps=50,
                       attack_step=10, predator_detection=200.0)
    keys = jax.random.split(jax.random.key(3), 3)
    actions = jax.random.randint(jax.random.key(4), (20, 3, 6), 0, 4)

    step_each = jax.vmap(env.step, in_axes=(None, 0, 0, None))

    @jax.jit
    def run_vmap():
        _, s = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
        return jax.lax.scan(lambda s, a: step_each(None, s, a, params)[1:3], s, actions)

    @jax.jit
    def run_last():
        _, s = env.reset(keys, params)
        s, r = jax.lax.scan(lambda s, a: env.step(None, s, a.T, params)[1:3], s, actions)
        return jax.tree.map(lambda x: jnp.moveaxis(x, -1, 0), s), jnp.swapaxes(r, 1, 2)

    (s1, r1), (s2, r2) = run_vmap(), run_last()
    np.testing.assert_allclose(np.asarray(s1.px), np.asarray(s2.px), rtol=1e-5, atol=1e-4)
    np.testing.assert_array_equal(np.asarray(s1.obs), np.asarray(s2.obs))
    np.testing.assert_array_equal(np.asarray(r1), np.asarray(r2))
    np.testing.assert_array_equal(np.asarray(s1.action), np.asarray(s2.action))


def test_render_command_writes_figures_and_a_gif(tmp_path):
    from jaxmarl_lab.cli import main

    assert main(["render", "predator_flocking", "--out", str(tmp_path), "--episodes", "2",
                 "--steps", "200", "max_agents=6", "max_steps=200", "attack_step=100"]) == 0
    for name in ("trajectory.png", "trajectory_1.png", "episode.gif"):
        assert (tmp_path / name).is_file(), name
    assert main(["render", "predator_flocking", "--out", str(tmp_path), "max_agent=6"]) == 2
