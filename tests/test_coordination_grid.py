"""The coordination grid game of paper 003 Sec. 5: starts, targets, penalty, options."""

import jax
import jax.numpy as jnp
import pytest

from jaxmarl_lab.core.errors import ConfigError
from jaxmarl_lab.core.registry import make

N, W, S, E, STAY = 0, 1, 2, 3, 4


def play(env, params, moves):
    """Step the pairs of actions; return the list of (reward, done, outcome, obs)."""
    _, state = env.reset(jax.random.PRNGKey(0), params)
    out = []
    for a in moves:
        obs, state, reward, done, info = env.step(jax.random.PRNGKey(0), state, jnp.array(a),
                                                  params)
        out.append((reward.tolist(), bool(done[0]), int(info["outcome"]), obs.tolist()))
    return out


def test_starts_are_the_texts_cells():
    env, params = make("coordination_grid")
    obs, _ = env.reset(jax.random.PRNGKey(0), params)
    assert obs.tolist() == [env.cell(5, 1), env.cell(5, 5)]
    assert env.num_cells == 25 and env.action_space.n == 4


def test_meeting_on_the_centre_in_four_steps_pays_ten_and_ends():
    env, params = make("coordination_grid", k=-6.0)
    steps = play(env, params, [(N, N), (N, N), (E, W), (E, W)])
    assert [s[1] for s in steps] == [False, False, False, True]
    assert steps[-1][0] == [10.0, 10.0] and steps[-1][2] == 1
    assert steps[-1][3] == [env.cell(3, 3)] * 2
    assert all(s[0] == [0.0, 0.0] for s in steps[:-1])


def test_the_fewest_steps_to_the_centre_are_a_real_episode():
    """Simultaneous moves: 4 (the test above). Alternating: agent 1 moves at steps 0, 2, 4,
    6 and agent 2 at 1, 3, 5, 7, so both stand on the centre after step 8, not before."""
    env, _ = make("coordination_grid")
    assert env.fewest_steps_to_centre == 4
    alt, ap = make("coordination_grid", moves="alternating")
    assert alt.fewest_steps_to_centre == 8
    steps = play(alt, ap, [(N, N), (N, N), (N, N), (N, N), (E, W), (E, W), (E, W), (E, W)])
    assert [s[2] for s in steps] == [0] * 7 + [1]
    near, _ = make("coordination_grid", start_1=(3, 2), start_2=(5, 3))
    assert near.fewest_steps_to_centre == 2


def test_meeting_on_the_top_pays_five():
    env, params = make("coordination_grid", k=-6.0)
    steps = play(env, params, [(N, N)] * 4 + [(E, W)] * 2)
    assert steps[-1][:3] == ([5.0, 5.0], True, 2)
    # on the way both crossed row 3 in columns 1 and 5: nobody stood on (3, 3)
    assert all(s[0] == [0.0, 0.0] and not s[1] for s in steps[:-1])


def test_a_lone_agent_on_the_centre_is_punished_a_lone_one_on_top_is_not():
    env, params = make("coordination_grid", k=-6.0)
    steps = play(env, params, [(N, N), (N, N), (E, N), (E, N), (S, W), (N, W)])
    assert steps[3][:2] == ([-6.0, -6.0], False)  # agent 1 alone on (3, 3)
    assert steps[4][:2] == ([0.0, 0.0], False)  # left it again
    # back on (3, 3) while the other stands on (1, 3): still "only one on (3, 3)"
    assert steps[5][3] == [env.cell(3, 3), env.cell(1, 3)]
    assert steps[5][:2] == ([-6.0, -6.0], False)
    alone_top = play(env, params, [(N, N)] * 4 + [(E, S)] * 2)
    assert alone_top[-1][3][0] == env.cell(1, 3) and alone_top[-1][:2] == ([0.0, 0.0], False)
    ends, p2 = make("coordination_grid", k=-6.0, solo_centre_ends=True)
    assert play(ends, p2, [(N, N), (N, N), (E, N), (E, N)])[-1][:3] == ([-6.0, -6.0], True, 0)


def test_walls_refuse_and_time_limit_truncates():
    env, params = make("coordination_grid", max_steps=3, reward_wall=-1.0)
    steps = play(env, params, [(S, E), (W, S), (N, N)])
    assert steps[0][0] == [-1.0, -1.0] and steps[0][3] == [env.cell(5, 1), env.cell(5, 5)]
    assert steps[1][0] == [-1.0, -1.0]
    assert [s[1] for s in steps] == [False, False, True] and steps[-1][2] == 0


def test_the_wall_penalty_is_each_agents_own():
    env, params = make("coordination_grid", reward_wall=-1.0)
    assert play(env, params, [(S, N)])[0][0] == [-1.0, 0.0]  # only agent 1 hit the wall
    assert play(env, params, [(N, E)])[0][0] == [0.0, -1.0]


def test_meeting_at_the_time_limit_terminates_and_blocking_spares_the_targets():
    env, params = make("coordination_grid", max_steps=4)
    _, state = env.reset(jax.random.PRNGKey(0), params)
    for a in [(N, N), (N, N), (E, W), (E, W)]:
        _, state, reward, done, info = env.step(jax.random.PRNGKey(0), state, jnp.array(a),
                                                params)
    assert reward.tolist() == [10.0, 10.0] and done.all()
    assert info["terminated"].all() and not info["truncated"].any()
    blocking, bp = make("coordination_grid", collisions="block")
    steps = play(blocking, bp, [(N, N)] * 4 + [(E, W)] * 2)
    assert steps[-1][:3] == ([5.0, 5.0], True, 2)  # both may stand on the top target


def test_collision_blocking_alternating_moves_and_stay():
    env, params = make("coordination_grid", size=5, start_1=(4, 2), start_2=(4, 4),
                       collisions="block")
    assert play(env, params, [(E, W)])[0][3] == [env.cell(4, 2), env.cell(4, 4)]
    free, fp = make("coordination_grid", start_1=(4, 2), start_2=(4, 4))
    assert play(free, fp, [(E, W)])[0][3] == [free.cell(4, 3)] * 2
    alt, ap = make("coordination_grid", moves="alternating", allow_stay=True)
    steps = play(alt, ap, [(N, N), (N, N), (STAY, STAY)])
    assert steps[0][3] == [alt.cell(4, 1), alt.cell(5, 5)]  # step 0: agent 1 moves
    assert steps[1][3] == [alt.cell(4, 1), alt.cell(4, 5)]  # step 1: agent 2 moves
    assert alt.action_space.n == 5


def test_k_is_a_traced_leaf():
    env, params = make("coordination_grid")

    def lone_centre_reward(k):
        p = params.replace(k=k)
        _, state = env.reset(jax.random.PRNGKey(0), p)
        state = state.replace(pos=jnp.array([[2, 1], [0, 0]]))
        return env.step(jax.random.PRNGKey(0), state, jnp.array([E, E]), p)[2][0]

    out = jax.jit(jax.vmap(lone_centre_reward))(jnp.array([0.0, -3.0, -15.0]))
    assert out.tolist() == [0.0, -3.0, -15.0]


@pytest.mark.parametrize("options, words", [
    ({"start_1": (6, 1)}, "outside the 5x5 grid"),
    ({"centre": (0, 3)}, "1-based"),
    ({"k": 1.0}, "less than or equal to 0"),
    ({"collisions": "bounce"}, "'allow' or 'block'"),
    ({"top": (3, 3)}, "different cells"),
])
def test_bad_options_give_one_sentence(options, words):
    with pytest.raises(ConfigError, match=words):
        make("coordination_grid", **options)
