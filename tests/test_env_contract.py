"""What every registered env promises (issue 10), whatever a policy or a caller hands it.

* Misuse is a one-sentence :class:`ConfigError` at trace time (``jax.eval_shape``: nothing
  is compiled): actions of the wrong shape or dtype, or not an array, name the shape and
  dtype expected; a params object of another env names both classes, in ``step`` and
  ``reset``.
* Property tests (hypothesis): valid, extreme (int32's range, +-1e30, +-inf) and NaN
  actions keep every float of the state, the observations and the rewards finite, and each
  env's invariants true at every step: robots inside the arena and off obstacles (grid
  cells, the transport aggregate's contact depth within ``CONTACT_TOL``), inactive robots
  inert (they do not move, observe zeros and earn nothing), counters and bags monotone.

Each env is built small (:data:`CASES`) and its rollout is jitted once per action dtype;
a new env fails :func:`test_every_registered_env_has_a_case` until it gets a case here.
"""

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import jaxmarl_lab
from jaxmarl_lab.core.errors import ConfigError
from jaxmarl_lab.core.spaces import Discrete
from jaxmarl_lab.dynamics import aggregate as A
from jaxmarl_lab.envs import bag_shaking

STEPS = 48
INT32 = np.iinfo(np.int32)


@dataclasses.dataclass(frozen=True)
class Case:
    env_id: str
    options: dict
    #: numpy checks of (env, params, first state, stacked step outputs)
    check: Callable
    #: traced params an example may change: (params, hypothesis data) -> params
    vary: Callable = lambda params, data: params
    #: extra per-step measure computed in the rollout: (env, state, params) -> array
    measure: Callable | None = None


def check_gridworld(env, params, s0, out):
    pos = out["state"].pos
    assert ((pos >= 0) & (pos < np.array([env.height, env.width]))).all()
    assert env.free[pos[..., 0], pos[..., 1]].all(), "a robot stands on an obstacle"
    active = s0.active
    assert active.sum() == int(params.num_active)
    assert (out["state"].active == active).all()
    assert (pos[:, ~active] == s0.pos[~active]).all()
    assert (out["reward"][:, ~active] == 0).all() and (out["obs"][:, ~active] == 0).all()
    allowed = [float(params.reward_target), float(params.reward_collision),
               float(params.reward_step)]
    assert np.isin(out["reward"][:, active], allowed).all()


def check_matrix_game(env, params, s0, out):
    payoff = np.asarray(params.payoff)
    for i in range(2):
        assert np.isin(out["reward"][:, i], payoff[i]).all()
    assert (out["obs"] == 0).all() and (out["state"].time == np.arange(1, STEPS + 1)).all()
    assert np.isin(out["info"]["outcome"], [1, 2]).all()


def check_coordination_grid(env, params, s0, out):
    pos = out["state"].pos
    assert ((pos >= 0) & (pos < env.size)).all()
    assert out["state"].active.all()
    step = np.abs(np.diff(np.concatenate([s0.pos[None], pos]), axis=0)).sum(-1)
    assert (step <= 1).all(), "an agent moved more than one cell"


def check_bag_shaking(env, params, s0, out):
    st_ = out["state"]
    grip = np.concatenate([s0.gripper[None], st_.gripper])
    assert ((grip >= 0) & (grip < bag_shaking.NUM_STATES)).all()
    moved = grip[1:] != grip[:-1]
    assert bag_shaking.MOVE_ALLOWED[grip[:-1], grip[1:]][moved].all(), "an illegal move"
    assert (st_.swing >= 0).all()
    assert (np.diff(np.concatenate([s0.elapsed[None], st_.elapsed]), axis=0) > 0).all()
    in_bag = np.concatenate([s0.in_bag[None], st_.in_bag])
    assert (in_bag[1:] <= in_bag[:-1]).all(), "an item came back into the bag"
    fallen = (in_bag[:-1].sum(-1) - in_bag[1:].sum(-1))
    assert np.allclose(out["reward"], float(params.reward_per_item) * fallen)


def check_predator_flocking(env, params, s0, out):
    st_ = out["state"]
    active = s0.active
    assert active.sum() == int(params.n_active) and (st_.active == active).all()
    for name in ("px", "py"):
        assert (getattr(st_, name)[:, ~active] == getattr(s0, name)[~active]).all()
    assert (st_.vx[:, ~active] == 0).all() and (st_.vy[:, ~active] == 0).all()
    assert (out["reward"][:, ~active] == 0).all() and (out["obs"][:, ~active] == 0).all()
    adjacency = out["info"]["adjacency"]
    assert not adjacency[:, ~active].any() and not adjacency[:, :, ~active].any()
    assert ((st_.action >= 0) & (st_.action < 4)).all()


def transport_depth(env, state, params):
    """The aggregate's deepest overlap with walls, cylinders and the gate (attached robots)."""
    ex, ey = A.attachments(state.theta, state.ax, state.ay)
    return A.penetration(state.cx, state.cy, ex, ey, state.active.astype(jnp.float32),
                         params.body, state.world)[0]


def check_transport(env, params, s0, out):
    st_ = out["state"]
    assert out["measure"].max() <= A.CONTACT_TOL, "the aggregate entered an obstacle or wall"
    assert ((st_.cx > 0) & (st_.cx < float(params.arena_length))).all()
    assert ((st_.cy > 0) & (st_.cy < float(params.arena_width))).all()
    vmax = float(params.max_wheel_speed)
    assert (np.abs(st_.wl) <= vmax).all() and (np.abs(st_.wr) <= vmax).all()
    off = ~st_.active
    assert (st_.wl[off] == 0).all() and (st_.wr[off] == 0).all()
    before = np.concatenate([s0.active[None], st_.active[:-1]])  # active when the step began
    # a robot is rewarded for a step it acted in, the one it fails at the end of included
    assert (out["reward"][~before] == 0).all() and (out["obs"][off] == 0).all()
    gamma = np.concatenate([s0.gamma[None], st_.gamma])
    assert (gamma[1:][~before] == gamma[:-1][~before]).all(), "a detached turret turned"
    assert (st_.active <= before).all(), "a detached robot came back"


def vary_transport(params, data):
    return params.replace(num_agents=jnp.int32(data.draw(st.integers(2, 4), label="robots")),
                          num_cylinders=jnp.int32(data.draw(st.integers(0, 2), label="cyl")),
                          gate=jnp.bool_(data.draw(st.booleans(), label="gate")))


# A corridor 1 m wide (the aggregate is 0.94 m across) with the cylinders and the gate 3 cm
# to 0.4 m ahead of the start, delta = the maximum wheel speed (10 cm/s, the default), so
# every action is a full-speed change, and a 0.2 s control period (the default is 0.1 s):
# within 48 steps of up to 2 cm the aggregate meets the walls, cylinders and gate
# (test_the_small_arena_is_one_of_contacts). Not covered: much longer steps (dt = 1 s, 10 cm
# a step) can end 4 mm inside a cylinder (docs/reliability.md).
SMALL_ARENA = dict(max_agents=4, num_agents=4, max_cylinders=2, num_cylinders=2, num_rays=8,
                   arena_length=3.0, arena_width=1.0, start_x=[0.5, 0.55], goal_x=[2.3, 2.5],
                   obstacle_x=[1.35, 1.45], gate_x=[1.35, 1.45], region_margin=0.48,
                   dt=0.2, delta=10.0, gate_opening=0.96, failure_fraction=0.5,
                   failure_horizon=24, max_steps=STEPS)

CASES = {
    "gridworld": Case("gridworld", dict(num_agents=3, max_steps=10), check_gridworld,
                      vary=lambda p, d: p.replace(num_active=jnp.int32(
                          d.draw(st.integers(1, 3), label="active")))),
    "matrix_game": Case("matrix_game", dict(game="climbing"), check_matrix_game),
    "coordination_grid": Case("coordination_grid", dict(allow_stay=True, collisions="block"),
                              check_coordination_grid),
    "bag_shaking": Case("bag_shaking", dict(num_agents=2, num_items=3), check_bag_shaking),
    "predator_flocking": Case(
        "predator_flocking", dict(max_agents=4, max_predators=1, n_predators=1,
                                  max_obstacles=1, n_obstacles=1, max_steps=STEPS,
                                  attack_step=4, predator_detection=200.0),
        check_predator_flocking,
        vary=lambda p, d: p.replace(n_active=jnp.int32(d.draw(st.integers(1, 4),
                                                              label="active")))),
    "transport": Case("transport", SMALL_ARENA, check_transport, vary=vary_transport,
                      measure=transport_depth),
    "transport_continuous": Case("transport", {**SMALL_ARENA, "action_type": "continuous"},
                                 check_transport, vary=vary_transport, measure=transport_depth),
}

_BUILT = {}


def built(name):
    """``(env, params, jitted rollout)`` of a case, built and jitted once."""
    if name not in _BUILT:
        case = CASES[name]
        env, params = jaxmarl_lab.make(case.env_id, **case.options)

        @jax.jit
        def rollout(key, params, actions):
            _, s0 = env.reset(key, params)

            def body(state, xs):
                actions, k = xs
                obs, state, reward, _, info = env.step(k, state, actions, params)
                out = {"state": state, "obs": obs, "reward": reward, "info": info}
                if case.measure is not None:
                    out["measure"] = case.measure(env, state, params)
                return state, out

            keys = jax.random.split(key, actions.shape[0])
            return s0, jax.lax.scan(body, s0, (actions, keys))[1]

        _BUILT[name] = env, params, rollout
    return _BUILT[name]


def action_values(space, kind: str):
    """float32 action values: valid ones, or extremes (NaN, +-inf, +-1e30, int32's range and
    the indices just outside a discrete space). The rollouts take float32 only, one compile
    per env; int32 actions go through ``Discrete.coerce`` (below) and are traced through
    every env by the misuse test."""
    if kind == "valid" and isinstance(space, Discrete):
        return st.integers(0, space.n - 1).map(float)
    if kind == "valid":
        return st.floats(space.low, space.high, width=32)
    edges = [np.nan, np.inf, -np.inf, 1e30, -1e30, float(INT32.min), float(INT32.max)]
    if isinstance(space, Discrete):
        edges += [-1.0, float(space.n), space.n - 0.5, -0.5]
    # as float32 values: 1e30 and int32's max are not, and newer hypothesis (6.177) refuses them
    edges = [float(np.float32(x)) for x in edges]
    return st.one_of(st.sampled_from(edges),
                     st.floats(width=32, allow_nan=True, allow_infinity=True))


def finite(tree) -> bool:
    return all(np.isfinite(leaf).all() for leaf in jax.tree.leaves(tree)
               if np.issubdtype(np.asarray(leaf).dtype, np.floating))


@pytest.mark.parametrize("name", sorted(CASES))
@settings(max_examples=6, deadline=None)
@given(data=st.data())
def test_any_actions_keep_the_state_finite_and_the_invariants_true(name, data):
    env, params, rollout = built(name)
    space = env.action_space
    elements = action_values(space, data.draw(st.sampled_from(["valid", "extreme"]),
                                              label="kind"))
    actions = data.draw(arrays(np.float32, (STEPS, env.num_agents, *space.shape),
                               elements=elements), label="actions")
    params = CASES[name].vary(params, data)
    seed = data.draw(st.integers(0, 2 ** 32 - 1), label="seed")
    s0, out = jax.device_get(rollout(jax.random.PRNGKey(seed), params, actions))
    assert finite(s0) and finite(out), "a NaN or inf in the state, observation or reward"
    CASES[name].check(env, params, s0, out)


@settings(max_examples=30, deadline=None)
@given(n=st.integers(1, 40), x=arrays(np.int32, 16, elements=st.one_of(
    st.sampled_from([INT32.min, INT32.max, -1, 0]), st.integers(INT32.min, INT32.max))),
    nan_action=st.integers(0, 39))
def test_int_actions_of_any_value_become_indices_in_range(n, x, nan_action):
    space = Discrete(n, nan_action=min(nan_action, n - 1))
    out = np.asarray(space.coerce(jnp.asarray(x)))
    assert out.dtype == np.int32 and ((out >= 0) & (out < n)).all()
    np.testing.assert_array_equal(out, np.clip(x, 0, n - 1))


def test_the_small_arena_is_one_of_contacts():
    """The transport cases' invariants are not vacuous: random held actions there touch walls
    or obstacles (a blocked move) in most episodes."""
    env, params, rollout = built("transport")
    rng = np.random.default_rng(0)  # each robot holds an action for 12 steps
    held = rng.integers(0, 9, (6, STEPS // 12, env.num_agents)).astype(np.float32)
    actions = np.repeat(held, 12, axis=1)
    blocked = [jax.device_get(rollout(jax.random.PRNGKey(seed), params, a))[1]["info"]
               ["blocked"].any() for seed, a in enumerate(actions)]
    assert sum(blocked) >= 3, blocked


def test_every_registered_env_has_a_case():
    assert {case.env_id for case in CASES.values()} >= set(jaxmarl_lab.list_envs())


# -- misuse -----------------------------------------------------------------------------


def trace_step(env, params, actions, state_params=None):
    """``env.step`` traced only (``eval_shape``: nothing runs or compiles), from a reset
    state; arrays go in as traced arguments, anything else is closed over."""
    key = jax.random.PRNGKey(0)
    state = jax.eval_shape(env.reset, key, state_params or params)[1]
    if isinstance(actions, jax.Array):
        return jax.eval_shape(env.step, key, state, actions, params)
    return jax.eval_shape(lambda s, p: env.step(key, s, actions, p), state, params)


@pytest.mark.parametrize("name", sorted(CASES))
def test_misuse_is_a_clear_error_at_trace_time(name):
    env, params, _ = built(name)
    space, cls = env.action_space, type(env).__name__
    shape = (env.num_agents, *space.shape)
    trace_step(env, params, jnp.zeros(shape, jnp.int32))  # the checks refuse only misuse
    trace_step(env, params, jnp.zeros(shape, jnp.float32))
    wrong = (env.num_agents + 1, *space.shape)
    with pytest.raises(ConfigError, match=rf"{cls} takes actions of shape "
                                          rf"\({env.num_agents},.*got shape \({wrong[0]},"):
        trace_step(env, params, jnp.zeros(wrong, jnp.int32))
    with pytest.raises(ConfigError, match=r"got shape \(\)"):
        trace_step(env, params, jnp.int32(0))
    for dtype in (jnp.complex64, jnp.bool_):
        with pytest.raises(ConfigError, match=rf"{cls} takes integer or real actions .*"
                                              rf"got dtype {jnp.dtype(dtype).name}"):
            trace_step(env, params, jnp.zeros(shape, dtype))
    with pytest.raises(ConfigError, match=f"{cls} takes actions as a numeric array"):
        trace_step(env, params, "north")
    # the params of another env, in step and in reset
    other = next(n for n in sorted(CASES) if CASES[n].env_id != CASES[name].env_id)
    foreign = built(other)[1]
    words = rf"{cls} takes params of type {type(params).__name__} .*got {type(foreign).__name__}"
    with pytest.raises(ConfigError, match=words):
        trace_step(env, foreign, jnp.zeros(shape, jnp.int32), state_params=params)
    with pytest.raises(ConfigError, match=words):
        jax.eval_shape(env.reset, jax.random.PRNGKey(0), foreign)
