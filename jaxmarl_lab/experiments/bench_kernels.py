"""What ``jaxmarl-lab bench`` times: env rollouts with random actions, and for each env a
bare reference kernel of its core computation (no wrappers, no resets, no observation
assembly, batch axis last), which is the yardstick a noisy shared machine cannot move:
env rate / bare rate measured in one run.

Every function here returns ``(fn, args)``: ``fn(*args)`` runs ``steps`` steps of a batch
in one ``lax.scan`` and returns the next ``args`` (so timed calls chain on a fresh state,
never a cached one), ready for :func:`jaxmarl_lab.experiments.bench.time_interleaved`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxmarl_lab.core.env import AutoReset


def _consumed(obs, reward, batch_axis: int):
    """One float per episode that depends on every observation and reward of a step: the
    rollouts carry its running sum, so that no part of the step (an observation nobody
    reads, say) is optimised away, as a learner reads them all."""
    obs = jnp.moveaxis(jnp.asarray(obs, jnp.float32), batch_axis, 0)
    reward = jnp.moveaxis(jnp.asarray(reward, jnp.float32), batch_axis, 0)
    return (obs.reshape(obs.shape[0], -1).sum(-1)
            + reward.reshape(reward.shape[0], -1).sum(-1))


def env_rollout(env, params, batch: int, steps: int):
    """``steps`` auto-reset steps of ``batch`` parallel episodes with uniformly random
    actions, each episode one ``vmap`` lane (how a vmapped learner steps an env); every
    observation and reward is consumed (:func:`_consumed`)."""
    env = AutoReset(env)
    n = env.num_agents
    keys = jax.random.split(jax.random.key(0), batch)
    # jitted: op by op (each bench entry starts with empty jit caches) the transport reset
    # compiled ~190 small programs, 5 s an entry
    _, states = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)

    def rollout(states, total, key):
        def one(carry, _):
            states, total, key = carry
            key, k_act, k_step = jax.random.split(key, 3)
            actions = jax.vmap(lambda k: env.action_space.sample(k, n))(
                jax.random.split(k_act, batch))
            obs, states, reward, *_ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(k_step, batch), states, actions, params)
            return (states, total + _consumed(obs, reward, 0), key), None

        return jax.lax.scan(one, (states, total, key), None, length=steps)[0]

    return rollout, (states, jnp.zeros(batch), jax.random.key(1))


def batch_last_rollout(env, params, batch: int, steps: int):
    """``steps`` steps of ``batch`` episodes of an env that steps a batch-last state itself
    (``env.batch_last``: reset from a vector of keys, actions ``[n, batch]``), with
    uniformly random actions, every observation and reward consumed; episodes run on past
    ``max_steps`` (no reset: the env's cost per step does not depend on it)."""
    n = env.num_agents
    _, world = jax.jit(env.reset)(jax.random.split(jax.random.key(0), batch), params)

    def rollout(world, total, key):
        def one(carry, _):
            world, total, key = carry
            key, k = jax.random.split(key)
            actions = jax.random.randint(k, (n, batch), 0, env.action_space.n)
            obs, world, reward, *_ = env.step(None, world, actions, params)
            return (world, total + _consumed(obs, reward, -1), key), None

        return jax.lax.scan(one, (world, total, key), None, length=steps)[0]

    return rollout, (world, jnp.zeros(batch), jax.random.key(1))


def rollout(env, params, batch: int, steps: int):
    """The env's own fastest batched layout: batch-last where the env has one, else vmap."""
    if getattr(env, "batch_last", False):
        return batch_last_rollout(env, params, batch, steps)
    return env_rollout(env, params, batch, steps)


def _chained(step, steps):
    """``fn(state) -> (state,)``: ``steps`` applications of ``step`` in one scan."""
    def fn(state):
        return (jax.lax.scan(lambda s, _: (step(s), None), state, None, length=steps)[0],)

    return fn


# -- grid world --------------------------------------------------------------------------


def gridworld_bare_kernel(num_agents: int, batch: int, steps: int):
    """The grid world's arithmetic alone: ``[n, B]`` state indices, a random action per
    robot, the move as one lookup in the flat ``next_state[S * 4]`` table, the reward
    (target, refused move, step) and the restart at the start cell when the target is
    reached or the env's default ``max_steps`` pass. The rewards are summed into the carry
    so that nothing is optimised away."""
    from jaxmarl_lab.envs.gridworld import DEFAULT_MAX_STEPS, GridWorld

    world = GridWorld(n_agents=num_agents)
    nxt, blocked = (jnp.asarray(t.reshape(-1)) for t in world.transitions)
    start = world.state_index(*world.start)
    target = world.state_index(*world.target)
    shape = (num_agents, batch)
    state = (jnp.full(shape, start, jnp.int32), jnp.zeros(shape, jnp.int32),
             jnp.zeros(shape, jnp.float32), jax.random.key(0))

    def step(state):
        s, t, total, key = state
        key, k = jax.random.split(key)
        flat = s * 4 + jax.random.randint(k, shape, 0, 4)
        there = nxt[flat]
        done = there == target
        reward = jnp.where(blocked[flat], -1.0, jnp.where(done, 1.0, 0.0))
        t = t + 1
        restart = done | (t >= DEFAULT_MAX_STEPS)
        return (jnp.where(restart, start, there), jnp.where(restart, 0, t), total + reward,
                key)

    return _chained(step, steps), (state,)


# -- flocking ----------------------------------------------------------------------------


def bare_flocking_step(state, params):
    """The reference kernel: alpha-lattice and navigation terms and the double integrator
    for ``[n, B]`` arrays, nothing else (no obstacles, predators, states or rewards)."""
    from jaxmarl_lab.dynamics import flocking as fl

    px, py, vx, vy = state
    active = jnp.ones(px.shape, bool)
    ax, ay = fl.alpha_term(px, py, vx, vy, active, params)
    adjacency = fl.neighbours(px, py, active, params.r_a)
    zero = jnp.zeros_like(px)
    nx, ny = fl.navigation_term(px, py, vx, vy, zero, zero, zero, zero, adjacency, params)
    return fl.integrate(px, py, vx, vy, ax + nx, ay + ny, 0.01)


def nearest_flocking_step(state, params, k: int):
    """:func:`bare_flocking_step` with each robot's interactions limited to its ``k``
    nearest neighbours within ``r_a`` (a topological neighbourhood; ties to the lower
    index), the neighbour-limited variant the scaling run measures against all pairs.

    It still needs every pair's squared distance to find the neighbours (``lax.top_k``
    over ``[B, n, n]``), then gathers the ``k`` chosen ones, so that the alpha term's
    transcendental work and the navigation term's local centroid run over ``n k`` pairs
    instead of ``n^2``. With ``k >= n - 1`` it is the all-pairs step, robots at one point
    included: they share the alpha term's velocity consensus (``alpha_term`` has no mask
    but the bump) and are not in each other's centroid (``flocking.neighbours``)."""
    from jaxmarl_lab.dynamics import flocking as fl

    px, py, vx, vy = (a.T for a in state)  # [B, n]: top_k works along the last axis
    n = px.shape[-1]
    dx, dy = px[:, None, :] - px[:, :, None], py[:, None, :] - py[:, :, None]  # p_j - p_i
    d2 = dx * dx + dy * dy
    other = ~jnp.eye(n, dtype=bool)
    near, idx = jax.lax.top_k(jnp.where(other & (d2 <= params.r_a ** 2), -d2, -jnp.inf),
                              min(k, n))  # [B, n, k]
    flat = idx.reshape(idx.shape[0], -1)

    def of_neighbours(a):  # a[b, idx[b, i, m]]
        return jnp.take_along_axis(a, flat, 1).reshape(idx.shape)

    nbx, nby, nbvx, nbvy = map(of_neighbours, (px, py, vx, vy))
    ex, ey = nbx - px[..., None], nby - py[..., None]
    # no mask: an empty slot (-inf) holds the robot itself or one beyond r_a (a robot at
    # the same point is a candidate), and both weigh 0
    fx, fy = fl.alpha_pairs(ex, ey, nbvx - vx[..., None], nbvy - vy[..., None], params)
    ax, ay = fx.sum(-1), fy.sum(-1)
    # the navigation term's local centroid of N_i and i (targets and their speeds 0)
    local = (jnp.isfinite(near) & (ex * ex + ey * ey > 0)).astype(px.dtype)
    count = 1.0 + local.sum(-1)
    centroid = tuple((a + jnp.sum(local * nb, -1)) / count
                     for a, nb in ((px, nbx), (py, nby), (vx, nbvx), (vy, nbvy)))
    zero = jnp.zeros_like(px)
    nx, ny = fl.navigation_pull(px, py, vx, vy, zero, zero, zero, zero, centroid, params)
    return fl.integrate(*(a.T for a in (px, py, vx, vy, ax + nx, ay + ny)), 0.01)


def flocking_bare_kernel(num_agents: int, batch: int, steps: int, nearest: int | None = None):
    """:func:`bare_flocking_step` (or with ``nearest``, :func:`nearest_flocking_step` of
    that many neighbours) for ``num_agents`` robots starting uniformly in a box of side
    60 m (predator_flocking's start), ``steps`` steps of ``batch`` flocks."""
    from jaxmarl_lab.dynamics import flocking as fl

    params = jax.tree.map(jnp.float32, fl.FlockingParams())
    start = tuple(jax.random.uniform(k, (num_agents, batch), minval=-30, maxval=30)
                  for k in jax.random.split(jax.random.key(2), 4))
    step = (functools.partial(bare_flocking_step, params=params) if nearest is None else
            functools.partial(nearest_flocking_step, params=params, k=nearest))
    return _chained(step, steps), (start,)


# -- transport ---------------------------------------------------------------------------


def transport_bare_kernel(num_robots: int, num_cylinders: int, batch: int, steps: int,
                          num_rays: int = 24):
    """The transport env's core arithmetic with nothing around it, as the reference for its
    entry: structure of arrays with the batch axis last (``[n, B]``, rays ``[n, K, B]``),
    one step = random wheel changes, headings, the closed-form rigid fit (eq. A4), the pose
    update with the walls as the only contact (a clamp), and the 24 rays of every robot
    against the walls, the gate, ``num_cylinders`` cylinders, the ring neighbours and the
    object. No reset, no failures, no observation assembly, no reward."""
    from jaxmarl_lab.dynamics import aggregate as A
    from jaxmarl_lab.dynamics import geometry as G
    from jaxmarl_lab.envs.transport import wrap

    n, b = num_robots, batch
    r_c, r_r, rho, axle, dt, mu_t, mu_r = 0.3, 0.085, 0.385, 0.14, 0.1, 1.0, 0.15
    ang = 2 * np.pi * np.arange(n) / n
    ax, ay = jnp.asarray(np.cos(ang), jnp.float32)[:, None], \
        jnp.asarray(np.sin(ang), jnp.float32)[:, None]
    rays = 2 * np.pi * np.arange(num_rays) / num_rays
    bx, by = (jnp.asarray(v, jnp.float32)[None, :, None] for v in (np.cos(rays), np.sin(rays)))
    rot = [(m, float(np.cos(2 * np.pi * m / n)), float(np.sin(2 * np.pi * m / n)))
           for m in A.neighbour_offsets(n) if m % n]
    key = jax.random.key(0)
    k1, k2, k3 = jax.random.split(key, 3)
    cyl = jax.random.uniform(k1, (2, num_cylinders, b), jnp.float32, 3.5, 5.5)
    state = (jax.random.uniform(k2, (b,), jnp.float32, 1.0, 2.5),  # cx
             jnp.full((b,), 3.0), jnp.zeros(b), jax.random.uniform(k3, (n, b), jnp.float32,
                                                                   -3.1, 3.1),  # theta, gamma
             jnp.zeros((n, b)), jnp.zeros((n, b)), cyl, jax.random.key(1))

    def one(state):
        cx, cy, th, gam, wl, wr, cyl, key = state
        key, k = jax.random.split(key)
        a = jax.random.randint(k, (n, b), 0, 9)
        wl = jnp.clip(wl + (a // 3 - 1) * 0.1, -10, 10)
        wr = jnp.clip(wr + (a % 3 - 1) * 0.1, -10, 10)
        c, s = G.cos_sin(th)
        ex, ey = c * ax - s * ay, s * ax + c * ay
        hc, hs = G.cos_sin(gam)  # the base heading relative to the object
        hx, hy = c * hc - s * hs, s * hc + c * hs
        v = 0.005 * (wl + wr)
        ux, uy = v * hx, v * hy
        rpx, rpy = -rho * ey, rho * ex
        am = n + mu_t
        sx, sy = rpx.sum(0), rpy.sum(0)
        big_ux, big_uy = ux.sum(0), uy.sum(0)
        t = (rpx * ux + rpy * uy).sum(0)
        om = (t - (sx * big_ux + sy * big_uy) / am) / (rho * rho * n + mu_r
                                                         - (sx * sx + sy * sy) / am)
        ext = r_c + 2 * r_r
        cx = jnp.clip(cx + dt * (big_ux - om * sx) / am, ext, 10 - ext)
        cy = jnp.clip(cy + dt * (big_uy - om * sy) / am, ext, 6 - ext)
        th = wrap(th + dt * om)
        gam = wrap(gam + dt * 0.01 * (wr - wl) / axle)
        ox, oy = (cx + rho * ex)[:, None], (cy + rho * ey)[:, None]
        dx = hx[:, None] * bx - hy[:, None] * by
        dy = hx[:, None] * by + hy[:, None] * bx
        near = G.ray_box_inside(ox, oy, dx, dy, 0.0, 0.0, 10.0, 6.0)
        near = jnp.minimum(near, G.ray_wall_with_gap(ox, oy, dx, dy, 5.0, 0.0, 6.0, 2.0, 4.0))
        for k_ in range(num_cylinders):
            near = jnp.minimum(near, G.ray_circle(ox, oy, dx, dy, cyl[0, k_], cyl[1, k_], r_c))
        for _, cm, sm in rot:
            jx = cx + rho * (cm * ex - sm * ey)
            jy = cy + rho * (sm * ex + cm * ey)
            near = jnp.minimum(near, G.ray_circle(ox, oy, dx, dy, jx[:, None], jy[:, None],
                                                  r_r))
        behind = G.ray_circle(ox, oy, dx, dy, cx, cy, r_c)
        p = jnp.where(near < behind, G.proximity(near, r_r, 2.0), 0.0)
        # the readings feed back (negligibly) so that they are not optimised away
        cx = cx + 1e-9 * p.sum((0, 1))
        return cx, cy, th, gam, wl, wr, cyl, key

    return _chained(one, steps), (state,)
