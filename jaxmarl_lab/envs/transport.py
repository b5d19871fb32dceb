"""Collective transport by a robot aggregate (paper 001, Sec. 3.1-3.2, 4.1-4.2).

Robots pre-attached around a cylinder push and pull it to a goal with no communication but
the object itself. The physics (the rigid-body fit of every robot's wheel-driven velocity,
the free turrets, contacts and proximity rays) is :mod:`jaxmarl_lab.dynamics.aggregate`;
this module is the task around it. docs/transport.md has the equations, the numbers and
every choice listed here.

World (Fig. 2). The arena is ``arena_length x arena_width`` (10 m x 6 m) with walls. The
object's centre starts uniformly in the start region ``x in start_x`` (left), the goal is
uniform in the goal region ``x in goal_x`` (right), both with ``y`` at least
``region_margin`` from the walls; the object's orientation and every robot's base heading
relative to it are uniform. Obstacles lie between: up to ``max_cylinders`` (static, 4)
cylinders of the object's size, uniform in ``x in obstacle_x`` and ``y`` inside the arena,
``num_cylinders`` (traced) of them present (they may overlap: the thesis's non-convex
obstacles); and/or a gate, a wall across the arena at ``x`` uniform in ``gate_x`` with an
opening of ``gate_opening`` (traced) whose centre is uniform where it fits. The opening
starts at the arena's width, which removes the wall; :func:`gate_curriculum` is the
schedule of Sec. 3.2.2.

Robots. ``max_agents`` (static, default 10) slots; the first ``num_agents`` (traced, 2..max)
are in use and evenly spaced on the rim, so 2..10 robots run in one compiled program.
``state.active`` marks the robots that are in use and have not failed; the others observe
zeros, earn zero reward, exert nothing and are not sensed. Failures (Sec. 4.2.2): each
episode draws ``F`` uniformly from ``0..floor(failure_fraction n)``, picks ``F`` of the
robots in use uniformly and, for each, a failure step uniform in ``1..failure_horizon``
(default ``max_steps``); a robot with failure step ``tau`` acts in steps ``0..tau-1`` and is
detached from then on (it releases the object, stops sensing and is not sensed).

Observation per robot, 31 values (Sec. 3.1.2, Fig. 1), in the robot's base frame:
``[|RG|, alpha, |RC|, beta, |CG|, p_0 .. p_23, v_l, v_r]``: distances in m, ``alpha`` and
``beta`` the angles in ``(-pi, pi]`` from the robot's axis to ``RG`` and ``RC``
(counter-clockwise positive), ``p_k`` the reading of the sensor at ``2 pi k / 24`` from the
axis (0 nothing within 2 m, 1 contact; see dynamics/aggregate.py), the wheel speeds in cm/s.
With ``observe_others`` a 32nd value: the mean, over the other attached robots, of their
mean proximity ``sum p / |p|`` (the state-prediction variant, Sec. 1.2 and 5.1).

Actions (Sec. 3.1.4). Discrete: 9 = ``{-delta, 0, +delta}^2`` wheel-speed changes, index
``3 i + j`` changing the left wheel by ``(i - 1) delta`` and the right by ``(j - 1)
delta``; continuous: ``(dv_l, dv_r)`` in ``[-delta, delta]``. ``delta`` = 0.1 cm/s per step,
the control period ``dt`` = 0.1 s (ARGoS's default tick), wheel speeds clipped to
``[-10, 10]`` cm/s. Bad values are clipped, not rejected, since a policy's output must
not crash a batch: a discrete index outside 0..8 is clipped into it (a float index is
rounded; NaN means 4, no change); a continuous NaN is 0 and anything else is clipped to
``[-delta, delta]``. A wrong shape or dtype (complex, bool) or the params of another env
is a :class:`ConfigError` at trace time (``Env.check_step``, as for every env).

Reward per robot, eq. 2: ``-2 + cos(CG, C_t - C_{t-1}) - mean(p)``, with ``CG`` taken
before the move (so moving straight at the goal scores 1), the cosine 0 when the object did
not move, and ``p`` the robot's readings after the move. Success (``terminated``): the
object's centre within ``goal_radius`` of the goal. ``truncated`` after ``max_steps``
(4500, traced). ``done`` covers every robot in use, failed ones too, so an episode whose
robots all failed still ends.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from pydantic import Field, model_validator

from jaxmarl_lab.core.config import Options
from jaxmarl_lab.core.env import Env
from jaxmarl_lab.core.registry import register_env
from jaxmarl_lab.core.spaces import Box, Discrete
from jaxmarl_lab.dynamics import aggregate as A
from jaxmarl_lab.dynamics import geometry as G
from jaxmarl_lab.dynamics.aggregate import Body, World

CM = 0.01  # wheel speeds are in cm/s (the thesis's unit), positions in m
NUM_DISCRETE = 9
#: observation layout: name -> slice, for the default 24 rays
OBS_FIELDS = {"rg": 0, "alpha": 1, "rc": 2, "beta": 3, "cg": 4}


def obs_layout(num_rays: int = 24, observe_others: bool = False) -> dict[str, slice]:
    """Where each part of a robot's observation lies."""
    out = {k: slice(i, i + 1) for k, i in OBS_FIELDS.items()}
    out["proximity"] = slice(5, 5 + num_rays)
    out["wheels"] = slice(5 + num_rays, 7 + num_rays)
    if observe_others:
        out["others"] = slice(7 + num_rays, 8 + num_rays)
    return out


@struct.dataclass
class TransportParams:
    """Traced parameters (sweep or vmap any of them)."""

    num_agents: jax.Array  # int32: robots in use, 2..max_agents
    max_steps: jax.Array  # int32
    dt: jax.Array  # s per control step
    delta: jax.Array  # cm/s: the wheel-speed change of one action
    max_wheel_speed: jax.Array  # cm/s
    body: Body
    sensor_range: jax.Array  # m
    arena_length: jax.Array  # m (x)
    arena_width: jax.Array  # m (y)
    start_x: jax.Array  # f32[2]
    goal_x: jax.Array  # f32[2]
    obstacle_x: jax.Array  # f32[2]
    gate_x: jax.Array  # f32[2]
    region_margin: jax.Array  # m
    goal_radius: jax.Array  # m
    num_cylinders: jax.Array  # int32, 0..max_cylinders
    gate: jax.Array  # bool
    gate_opening: jax.Array  # m
    failure_fraction: jax.Array  # f
    failure_horizon: jax.Array  # int32: failure steps are uniform in 1..this
    curriculum_shrink: jax.Array  # m per stage of the gate curriculum (0: no curriculum)
    curriculum_every: jax.Array  # int32: training episodes per stage


@struct.dataclass
class TransportState:
    cx: jax.Array  # object centre, m
    cy: jax.Array
    theta: jax.Array  # object orientation, rad
    gamma: jax.Array  # f32[n]: base heading relative to the object, rad
    wl: jax.Array  # f32[n]: wheel speeds, cm/s
    wr: jax.Array
    ax: jax.Array  # f32[n]: attachment directions in the object frame
    ay: jax.Array
    in_use: jax.Array  # bool[n]
    fail_time: jax.Array  # int32[n]: first step at which the robot is detached
    active: jax.Array  # bool[n]: in use and not failed
    goal_x: jax.Array
    goal_y: jax.Array
    world: World
    time: jax.Array  # int32


def gate_curriculum(episode, arena_width, min_opening, shrink=0.5, every=50):
    """Sec. 3.2.2: the gate opening of episode ``episode`` (0-based, traced or not): the
    arena's width, shrunk by ``shrink`` m every ``every`` episodes, never below
    ``min_opening`` (twice the aggregate's largest extent, :func:`aggregate_extent`)."""
    steps = jnp.floor_divide(jnp.asarray(episode), every)
    return jnp.maximum(arena_width - shrink * steps, min_opening)


def aggregate_extent(body: Body):
    """The aggregate's largest extent: its diameter ``2 (r_C + 2 r_R)``."""
    return 2.0 * (body.object_radius + 2.0 * body.robot_radius)


@dataclasses.dataclass(frozen=True)
class Transport(Env):
    """``max_agents`` robot slots around one cylinder; see the module docstring."""

    max_agents: int = 10
    max_cylinders: int = 4
    num_rays: int = 24
    action_type: str = "discrete"
    observe_others: bool = False
    #: bounds of a continuous action (the option ``delta`` at build time)
    action_bound: float = 0.1
    reset_mode = "team"
    params_type = TransportParams

    @property
    def num_agents(self) -> int:
        return self.max_agents

    @property
    def obs_size(self) -> int:
        return 7 + self.num_rays + int(self.observe_others)

    @property
    def observation_space(self) -> Box:
        return Box(-np.inf, np.inf, (self.obs_size,))

    @property
    def action_space(self):
        if self.action_type == "discrete":
            return Discrete(NUM_DISCRETE, nan_action=4)  # 4: no change
        return Box(-self.action_bound, self.action_bound, (2,))

    def default_params(self) -> TransportParams:
        return build(TransportOptions(max_agents=self.max_agents,
                                      num_agents=min(4, self.max_agents),
                                      max_cylinders=self.max_cylinders,
                                      num_rays=self.num_rays, action_type=self.action_type,
                                      observe_others=self.observe_others,
                                      delta=self.action_bound))[1]

    # -- reset ---------------------------------------------------------------------------

    def episode_params(self, params: TransportParams, episode) -> TransportParams:
        """With the curriculum on (``curriculum_shrink > 0``) the gate opening of training
        episode ``episode`` is :func:`gate_curriculum`'s, down to ``params.gate_opening``."""
        staged = gate_curriculum(episode, params.arena_width, params.gate_opening,
                                 params.curriculum_shrink, params.curriculum_every)
        return params.replace(gate_opening=jnp.where(params.curriculum_shrink > 0, staged,
                                                     params.gate_opening))

    def reset(self, key, params: TransportParams):
        self.check_params(params)
        n, k = self.max_agents, self.max_cylinders
        f32 = jnp.float32
        # one draw of every uniform number an episode needs (one RNG call, no splits)
        sizes = [k, k] + [1] * 8 + [n, n, n]
        u = iter(jnp.split(jax.random.uniform(key, (sum(sizes),), f32),
                           np.cumsum(sizes)[:-1]))
        n_use = params.num_agents
        idx = jnp.arange(n)
        in_use = idx < n_use
        # attachment directions, evenly spaced (slots not in use get angle 0)
        ax, ay = G.cos_sin(wrap(2 * jnp.pi * jnp.where(in_use, idx, 0) / n_use))
        margin = params.region_margin

        def uniform(lo, hi):
            return lo + (hi - lo) * next(u)

        cyl_r = params.body.object_radius
        width = params.arena_width
        world = World(
            width=params.arena_length, height=width,
            cyl_x=uniform(params.obstacle_x[0], params.obstacle_x[1]),
            cyl_y=uniform(cyl_r, width - cyl_r),
            cyl_on=jnp.arange(k) < params.num_cylinders, cyl_r=cyl_r,
            gate_x=uniform(params.gate_x[0], params.gate_x[1])[0],
            gate_lo=f32(0), gate_hi=f32(0))
        opening = jnp.where(params.gate, jnp.minimum(params.gate_opening, width),
                            2 * width + 2)
        half = 0.5 * opening
        centre = uniform(jnp.minimum(half, 0.5 * width), jnp.maximum(width - half, 0.5 * width))
        world = world.replace(gate_lo=centre[0] - half, gate_hi=centre[0] + half)
        cx, cy = uniform(params.start_x[0], params.start_x[1]), uniform(margin, width - margin)
        theta = uniform(-jnp.pi, jnp.pi)
        goal_x = uniform(params.goal_x[0], params.goal_x[1])
        goal_y = uniform(margin, width - margin)
        # failures: F ~ U{0..floor(f n)}, F of the robots in use, each at a uniform step
        max_fail = jnp.floor(params.failure_fraction * n_use + 1e-6).astype(jnp.int32)
        n_fail = jnp.minimum(jnp.floor(next(u)[0] * (max_fail + 1)).astype(jnp.int32), max_fail)
        order = jnp.where(in_use, next(u), 2.0)
        rank = (order[None, :] < order[:, None]).sum(-1)  # rank of each robot among those in use
        fails = in_use & (rank < n_fail)
        horizon = params.failure_horizon
        when = jnp.minimum(1 + jnp.floor(next(u) * horizon).astype(jnp.int32), horizon)
        fail_time = jnp.where(fails, when, jnp.iinfo(jnp.int32).max).astype(jnp.int32)
        state = TransportState(
            cx=cx[0], cy=cy[0], theta=theta[0], gamma=uniform(-jnp.pi, jnp.pi),
            wl=jnp.zeros(n, f32), wr=jnp.zeros(n, f32),
            ax=ax, ay=ay,
            in_use=in_use, fail_time=fail_time, active=in_use,
            goal_x=goal_x[0], goal_y=goal_y[0], world=world, time=jnp.int32(0))
        return self.observe(state, params), state

    # -- observation ---------------------------------------------------------------------

    def headings(self, state: TransportState):
        return G.cos_sin(wrap(state.theta + state.gamma))

    def observe(self, state: TransportState, params: TransportParams, attached=None):
        """``obs[n, obs_size]`` of ``state``; zero rows for inactive robots. ``attached``:
        the world attachment directions if already known."""
        body = params.body
        ex, ey = attached if attached is not None else \
            A.attachments(state.theta, state.ax, state.ay)
        hx, hy = self.headings(state)
        w = state.active.astype(jnp.float32)
        p = A.proximity_readings(state.cx, state.cy, ex, ey, hx, hy, w, params.num_agents, body,
                                 state.world, self.num_rays, params.sensor_range)
        rho = body.ring
        px, py = state.cx + rho * ex, state.cy + rho * ey
        rgx, rgy = state.goal_x - px, state.goal_y - py
        rcx, rcy = -rho * ex, -rho * ey

        def polar(x, y):  # distance and angle from the robot's axis
            return jnp.sqrt(x * x + y * y), G.atan2(hx * y - hy * x, hx * x + hy * y)

        rg, alpha = polar(rgx, rgy)
        rc, beta = polar(rcx, rcy)
        cgx, cgy = state.goal_x - state.cx, state.goal_y - state.cy
        cg = jnp.broadcast_to(jnp.sqrt(cgx * cgx + cgy * cgy), rg.shape)
        cols = [rg[:, None], alpha[:, None], rc[:, None], beta[:, None], cg[:, None], p,
                state.wl[:, None], state.wr[:, None]]
        if self.observe_others:
            mean_p = p.mean(-1)
            others = w.sum() - w
            cols.append(jnp.where(others > 0, (w * mean_p).sum() - w * mean_p, 0.0)[:, None]
                        / jnp.maximum(others, 1.0)[:, None])
        obs = jnp.concatenate(cols, axis=-1)
        return jnp.where(state.active[:, None], obs, 0.0)

    # -- step ----------------------------------------------------------------------------

    def wheel_changes(self, actions, params: TransportParams):
        """``(dv_l, dv_r)[n]`` in cm/s from actions read by ``check_step`` (module doc)."""
        d = params.delta
        if self.action_type == "discrete":
            return (actions // 3 - 1) * d, (actions % 3 - 1) * d
        a = jnp.clip(actions, -d, d)
        return a[:, 0], a[:, 1]

    def step(self, key, state: TransportState, actions, params: TransportParams):
        del key  # the dynamics are deterministic; failures were drawn at reset
        actions = self.check_step(actions, params)
        body = params.body
        dl, dr = self.wheel_changes(actions, params)
        on = state.active
        vmax = params.max_wheel_speed
        wl = jnp.where(on, jnp.clip(state.wl + dl, -vmax, vmax), 0.0)
        wr = jnp.where(on, jnp.clip(state.wr + dr, -vmax, vmax), 0.0)
        hx, hy = self.headings(state)
        ex, ey = A.attachments(state.theta, state.ax, state.ay)
        speed = 0.5 * (wl + wr) * CM
        w = on.astype(jnp.float32)
        vx, vy, omega = A.rigid_fit(speed * hx, speed * hy, ex, ey, w, body)
        dt = params.dt
        cx, cy, theta, ex, ey, blocked = A.resolve_contacts(
            state.cx, state.cy, state.theta, state.cx + dt * vx, state.cy + dt * vy,
            state.theta + dt * omega, state.ax, state.ay, w, body, state.world)
        gamma = wrap(state.gamma + jnp.where(on, dt * (wr - wl) * CM / body.axle, 0.0))
        theta = wrap(theta)
        time = state.time + 1
        active = state.in_use & (time < state.fail_time)
        new = state.replace(cx=cx, cy=cy, theta=theta, gamma=gamma, wl=jnp.where(active, wl, 0.0),
                            wr=jnp.where(active, wr, 0.0), active=active, time=time)
        obs = self.observe(new, params, (ex, ey))
        # the readings as the observation holds them (a failed robot's are 0): with the
        # sensing as a second consumer XLA duplicates that whole fusion, 3x the step
        p = obs[:, len(OBS_FIELDS):len(OBS_FIELDS) + self.num_rays]
        reward = eq2_reward(state.goal_x - state.cx, state.goal_y - state.cy,
                            cx - state.cx, cy - state.cy, p)
        # every robot that acted in this step, one that fails at its end included: its last
        # transition (terminal for it) carries eq. 2 for the move it made, with p = 0, since
        # a failed robot senses nothing (its readings after the move are the zeros it
        # observes; with readings of its own XLA would sense the whole ring twice)
        reward = jnp.where(on, reward, 0.0)
        dist = jnp.sqrt((new.goal_x - cx) ** 2 + (new.goal_y - cy) ** 2)
        success = dist <= params.goal_radius
        timeout = (time >= params.max_steps) & ~success
        terminated, truncated = success & state.in_use, timeout & state.in_use
        info = {"terminated": terminated, "truncated": truncated, "success": success,
                "distance": dist, "blocked": blocked, "time": time,
                "num_active": active.sum()}
        return obs, new, reward, terminated | truncated, info


def wrap(angle):
    """An angle that left ``[-pi, pi)`` by less than a turn, brought back into it."""
    return jnp.where(angle >= jnp.pi, angle - 2 * jnp.pi,
                     jnp.where(angle < -jnp.pi, angle + 2 * jnp.pi, angle))


def eq2_reward(cgx, cgy, dx, dy, p):
    """Eq. 2 per robot: ``-2 + cos(CG, dC) - mean(p)``; the cosine is 0 when ``dC`` or
    ``CG`` is zero."""
    norm = jnp.sqrt(cgx * cgx + cgy * cgy) * jnp.sqrt(dx * dx + dy * dy)
    cos = jnp.where(norm > 0, (cgx * dx + cgy * dy) / jnp.where(norm > 0, norm, 1.0), 0.0)
    return -2.0 + cos - p.mean(-1)


# -- the scripted baseline ---------------------------------------------------------------


@struct.dataclass
class ScriptedGains:
    """Gains of :func:`scripted_policy` (traced; the defaults were picked by a small grid
    search on 100 episodes with 2 and 4 cylinders and the gate, 4 robots)."""

    repulse: float = 1.0  # weight of the obstacle push-away direction
    turn: float = 6.0  # wheel-speed difference (cm/s) per unit sin(heading error)
    clear: float = 0.4  # readings below this (farther than 1.2 m) are ignored
    ahead: float = 0.3  # only sensors within acos(this) of the goal's direction count


def scripted_policy(env: Transport, params: TransportParams, obs,
                    gains: ScriptedGains = ScriptedGains()):
    """The hand-written baseline: every robot, from its own observation only, heads for the
    goal, bent away from what its outward sensors see ahead of it (within ``acos(ahead)``
    of the goal's direction, nearer than the ``clear`` reading), and drives its wheels
    towards the speeds that would do that; the contacts let the aggregate slide round what
    it still touches. Sensors facing the object are ignored: they see the robot's
    neighbours on the ring, always. It has no memory, so it cannot search along a wall for
    the gate's opening (the thesis's naive value-based policies fail the same way).
    Returns actions of ``env``'s action type."""
    lay = obs_layout(env.num_rays, env.observe_others)
    alpha, beta = obs[:, lay["alpha"]][:, 0], obs[:, lay["beta"]][:, 0]
    p = obs[:, lay["proximity"]]
    wl, wr = obs[:, lay["wheels"]][:, 0], obs[:, lay["wheels"]][:, 1]
    ang = 2 * np.pi * np.arange(env.num_rays) / env.num_rays
    bx, by = jnp.asarray(np.cos(ang), jnp.float32), jnp.asarray(np.sin(ang), jnp.float32)
    (cb, sb), (gx, gy) = G.cos_sin(beta), G.cos_sin(alpha)
    outward = (bx * cb[:, None] + by * sb[:, None]) < 0
    ahead = (bx * gx[:, None] + by * gy[:, None]) > gains.ahead
    push = jnp.where(outward & ahead & (p > gains.clear), p * p, 0.0)
    rx, ry = -(push * bx).sum(-1), -(push * by).sum(-1)
    tx, ty = gx + gains.repulse * rx, gy + gains.repulse * ry
    norm = jnp.sqrt(tx * tx + ty * ty)
    cos_err, sin_err = tx / jnp.maximum(norm, 1e-9), ty / jnp.maximum(norm, 1e-9)
    vmax = params.max_wheel_speed
    forward = vmax * cos_err
    diff = gains.turn * sin_err * jnp.sign(cos_err + 1e-6)
    tl = jnp.clip(forward - 0.5 * diff, -vmax, vmax)
    tr = jnp.clip(forward + 0.5 * diff, -vmax, vmax)
    d = params.delta
    if env.action_type == "discrete":
        sl = jnp.where(tl > wl + 0.5 * d, 1, jnp.where(tl < wl - 0.5 * d, -1, 0))
        sr = jnp.where(tr > wr + 0.5 * d, 1, jnp.where(tr < wr - 0.5 * d, -1, 0))
        return (3 * (sl + 1) + (sr + 1)).astype(jnp.int32)
    return jnp.stack([jnp.clip(tl - wl, -d, d), jnp.clip(tr - wr, -d, d)], -1)


# -- options -----------------------------------------------------------------------------


def _interval(description: str, default):
    return Field(default, min_length=2, max_length=2, description=description)


class TransportOptions(Options):
    """Options of ``make("transport", ...)``; lengths in m, wheel speeds in cm/s."""

    num_agents: int = Field(4, ge=2, description="robots in use (traced), <= max_agents")
    max_agents: int = Field(10, ge=2, le=64, description="robot slots (static)")
    action_type: Literal["discrete", "continuous"] = "discrete"
    delta: float = Field(0.1, gt=0, description="wheel-speed change per step, cm/s")
    max_wheel_speed: float = Field(10.0, gt=0, description="wheel speeds stay in +-this, cm/s")
    dt: float = Field(0.1, gt=0, description="control period, s")
    max_steps: int = Field(4500, ge=1, description="time limit in steps")
    object_radius: float = Field(0.3, gt=0, description="r_C, m; cylinders are this size too")
    robot_radius: float = Field(0.085, gt=0, description="r_R (a foot-bot), m")
    axle: float = Field(0.14, gt=0, description="wheel separation L, m")
    object_friction: float = Field(1.0, gt=0, description="mu_t of eq. A3, in robots")
    object_spin_friction: float = Field(0.15, gt=0, description="mu_r of eq. A3, robots x m^2")
    num_rays: int = Field(24, ge=1, le=360, description="proximity sensors per robot (static)")
    sensor_range: float = Field(2.0, gt=0, description="proximity range, m")
    observe_others: bool = Field(False, description="append the others' mean proximity")
    arena_length: float = Field(10.0, gt=0, description="x extent, start to goal, m")
    arena_width: float = Field(6.0, gt=0, description="y extent, m")
    start_x: list[float] = _interval("x range of the object's start", [1.0, 2.5])
    goal_x: list[float] = _interval("x range of the goal", [7.5, 9.0])
    obstacle_x: list[float] = _interval("x range of cylinder centres", [3.5, 6.5])
    gate_x: list[float] = _interval("x range of the gate", [4.0, 6.0])
    region_margin: float = Field(1.0, ge=0, description="start/goal y keep this off the walls")
    goal_radius: float = Field(0.25, gt=0, description="success: object centre this near")
    max_cylinders: int = Field(4, ge=0, le=16, description="cylinder slots (static)")
    num_cylinders: int = Field(0, ge=0, description="cylinders present (traced)")
    gate: bool = Field(False, description="put the gate wall across the arena")
    gate_opening: float | None = Field(None, gt=0, description="m; default the arena width "
                                       "(no wall), with the curriculum 2 x the aggregate's "
                                       "diameter")
    curriculum: bool = Field(False, description="training episodes follow the gate "
                             "curriculum (Sec. 3.2.2) down to gate_opening")
    curriculum_shrink: float = Field(0.5, gt=0, description="m the opening shrinks per stage")
    curriculum_every: int = Field(50, ge=1, description="training episodes per stage")
    failure_fraction: float = Field(0.0, ge=0, le=1, description="f: at most floor(f n) fail")
    failure_horizon: int | None = Field(None, ge=1, description="failure steps uniform in "
                                        "1..this (default max_steps)")

    @model_validator(mode="after")
    def _consistent(self):
        if self.num_agents > self.max_agents:
            raise ValueError(f"num_agents = {self.num_agents} exceeds max_agents = "
                             f"{self.max_agents}")
        if self.num_cylinders > self.max_cylinders:
            raise ValueError(f"num_cylinders = {self.num_cylinders} exceeds max_cylinders = "
                             f"{self.max_cylinders}")
        for name in ("start_x", "goal_x", "obstacle_x", "gate_x"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi <= self.arena_length:
                raise ValueError(f"{name} = {[lo, hi]} must be an interval inside "
                                 f"[0, arena_length = {self.arena_length}]")
        extent = self.object_radius + 2 * self.robot_radius
        if self.start_x[0] < extent or self.goal_x[1] > self.arena_length - extent or \
                2 * self.region_margin > self.arena_width or self.region_margin < extent:
            raise ValueError(f"the start and goal regions must keep the aggregate (radius "
                             f"{extent:.3f} m) inside the arena")
        if self.curriculum and not self.gate:
            raise ValueError("curriculum = true needs gate = true (it stages the gate opening)")
        return self


def params_body(options: TransportOptions) -> Body:
    f32 = jnp.float32
    return Body(object_radius=f32(options.object_radius), robot_radius=f32(options.robot_radius),
                axle=f32(options.axle), friction=f32(options.object_friction),
                spin_friction=f32(options.object_spin_friction))


def build(options: TransportOptions) -> tuple[Transport, TransportParams]:
    env = Transport(max_agents=options.max_agents, max_cylinders=options.max_cylinders,
                    num_rays=options.num_rays, action_type=options.action_type,
                    observe_others=options.observe_others, action_bound=options.delta)
    f32 = jnp.float32
    opening = options.gate_opening
    if opening is None:  # no wall; with the curriculum, its floor is the thesis's
        opening = (2 * float(aggregate_extent(params_body(options))) if options.curriculum
                   else options.arena_width)
    horizon = options.max_steps if options.failure_horizon is None else options.failure_horizon
    params = TransportParams(
        num_agents=jnp.int32(options.num_agents), max_steps=jnp.int32(options.max_steps),
        dt=f32(options.dt), delta=f32(options.delta),
        max_wheel_speed=f32(options.max_wheel_speed),
        body=params_body(options), sensor_range=f32(options.sensor_range),
        arena_length=f32(options.arena_length),
        arena_width=f32(options.arena_width), start_x=jnp.asarray(options.start_x, f32),
        goal_x=jnp.asarray(options.goal_x, f32), obstacle_x=jnp.asarray(options.obstacle_x, f32),
        gate_x=jnp.asarray(options.gate_x, f32), region_margin=f32(options.region_margin),
        goal_radius=f32(options.goal_radius), num_cylinders=jnp.int32(options.num_cylinders),
        gate=jnp.bool_(options.gate), gate_opening=f32(opening),
        failure_fraction=f32(options.failure_fraction), failure_horizon=jnp.int32(horizon),
        curriculum_shrink=f32(options.curriculum_shrink if options.curriculum else 0.0),
        curriculum_every=jnp.int32(options.curriculum_every))
    return env, params


register_env("transport", TransportOptions, build,
             "collective transport: robots gripping a cylinder push it to a goal (paper 001)")
