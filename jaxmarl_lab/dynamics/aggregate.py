r"""A planar rigid aggregate: N differential-drive robots gripping a cylinder (paper 001,
Sec. 3.1.1 and 3.1.4), its contacts with a static world, and the robots' proximity rays.

Everything is a pure function of one world's arrays (robots on the leading axis, x and y
as separate arrays); a batch of worlds is a ``vmap``. Units: metres, seconds, radians.

The aggregate
-------------
The object is a disc of radius :math:`r_C` at :math:`c` with orientation :math:`\theta`.
Robot :math:`i` (radius :math:`r_R`) grips it at a fixed rim point, so its centre is

.. math:: p_i = c + \rho\, e_i, \qquad \rho = r_C + r_R, \qquad e_i = R(\theta)\, a_i,

with :math:`a_i` the unit attachment direction in the object frame (evenly spaced,
:math:`a_i = (\cos 2\pi i/n, \sin 2\pi i/n)` for the :math:`n` robots in use). Each robot
has a free (non-actuated) turret: its base heading relative to the object,
:math:`\gamma_i`, turns with its wheel-speed difference, and the world heading is
:math:`\psi_i = \theta + \gamma_i`:

.. math:: \gamma_i' = \gamma_i + \Delta t\, (v_{r,i} - v_{l,i}) / L .   \qquad (A1)

Because the turret is free, that turning puts no torque on the object. What a robot does
push with is its wheels' common speed along its heading: on its own it would move its
centre with the *intended velocity*

.. math:: u_i = \tfrac12 (v_{l,i} + v_{r,i})\, h_i, \quad h_i = (\cos\psi_i, \sin\psi_i). \quad (A2)

Being gripped, it can only move with the rigid body: the object's velocity
:math:`(V, \Omega)` moves robot :math:`i`'s centre at :math:`V + \Omega\, r_i^\perp` with
:math:`r_i = \rho e_i` and :math:`(x, y)^\perp = (-y, x)`. The object's motion is the
rigid-body velocity that best fits every attached robot's intended velocity, the object's
own floor friction acting as a pull towards rest (a ridge regulariser):

.. math:: (V, \Omega) = \arg\min \sum_i w_i \,|V + \Omega r_i^\perp - u_i|^2
          + \mu_t |V|^2 + \mu_r \Omega^2 ,   \qquad (A3)

:math:`w_i \in \{0, 1\}` the attached (in use and not failed) robots, :math:`\mu_t`
(``object_friction``, in robots) and :math:`\mu_r` (``object_spin_friction``, in robots
:math:`\times` m^2). With :math:`A = \sum w_i`, :math:`S = \sum w_i r_i^\perp`,
:math:`Q = \sum w_i |r_i|^2 = \rho^2 A`, :math:`U = \sum w_i u_i` and
:math:`T = \sum w_i\, r_i^\perp \cdot u_i`, the normal equations are the 3x3 system
:math:`(A + \mu_t) V + \Omega S = U`, :math:`S \cdot V + (Q + \mu_r)\Omega = T`, whose
Schur complement gives the closed form (no linear solve):

.. math:: \Omega = \frac{T - S\cdot U/(A+\mu_t)}{Q + \mu_r - |S|^2/(A+\mu_t)}, \qquad
          V = \frac{U - \Omega S}{A + \mu_t} .   \qquad (A4)

The denominator is positive (:math:`|S|^2 \le A Q` by Cauchy-Schwarz and
:math:`\mu_r > 0`); with no robot attached :math:`V = 0, \Omega = 0`. With the robots
evenly spaced :math:`S = 0` and (A4) splits into :math:`V = U/(A + \mu_t)` (the mean push,
damped by friction) and :math:`\Omega = T/(\rho^2 A + \mu_r)` (the mean tangential push).
The pose then advances by :math:`c' = c + \Delta t V`, :math:`\theta' = \theta + \Delta t
\Omega`, subject to the contacts below.

Why this is the implicit push-pull coupling of Sec. 3.1.3: no robot moves as it intends.
Each one moves as the whole aggregate's compromise, :math:`V + \Omega r_i^\perp`, and the
residual :math:`u_i - (V + \Omega r_i^\perp)` is exactly the "error term" the thesis
describes. Two robots pushing in opposite directions cancel (no translation, and no
rotation when their pushes are radial); equal pushes add; a robot pushing sideways against
the others turns the object. A robot learns what the others do only through the object's
resulting motion, which it senses in :math:`\vec{RC}`, :math:`\vec{CG}` and its own
displacement: communication through the object, with no messages.

A failed robot (Sec. 4.2.2: loss of power, the gripper releases) has :math:`w_i = 0`: it
drops out of (A3), exerts nothing, blocks nothing and is sensed by no one.

Contacts
--------
The aggregate (the object's disc and every attached robot's disc) cannot pass through the
static world: the arena walls (a box), cylinders and a gate (a vertical wall with an
opening; its two pieces are segments, so their ends are solid). :func:`resolve_contacts`
moves the aggregate to the proposed pose; if a disc would penetrate, the pose is pushed out
along the deepest contact's normal by its depth (the normal part of the motion is removed,
so the aggregate slides along a wall or around a cylinder); if the pushed-out pose still
penetrates something (a corner, two contacts at once) the whole motion of the step is
rejected and the aggregate stays where it was. That second check is linearised (a
contact's depth after the push is ``d - depth (n . n_c)``: exact for walls, first order for
curved contacts) over each disc's two deepest contacts, which covers every pair of
simultaneous contacts. Contact is frictionless and inelastic.

Proximity rays
--------------
Each attached robot has ``num_rays`` sensors evenly around its base (sensor ``k`` at angle
:math:`2\pi k / K` from its heading, counter-clockwise), ranging against the cylinders,
the gate, the walls and the other attached robots; :func:`geometry.proximity` maps
the distance from the robot's rim to a reading (1 at contact, 0 at ``sensor_range`` and
beyond). The gripped object occludes what lies behind it but does not itself register
(every robot touches it at all times, so it would be a constant). Only the nearest
neighbours on the ring can be seen past the object: offsets :math:`\pm 1` (and
:math:`\pm 2` when more than four robots may be in use) are cast, which the tests check
against all pairs.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxmarl_lab.dynamics import geometry as G


@struct.dataclass
class Body:
    """The aggregate's dimensions and friction (traced: sweep any of them)."""

    object_radius: jnp.ndarray  # r_C, m
    robot_radius: jnp.ndarray  # r_R, m
    axle: jnp.ndarray  # L, wheel separation, m
    friction: jnp.ndarray  # mu_t, in robots
    spin_friction: jnp.ndarray  # mu_r, in robots x m^2

    @property
    def ring(self):
        """rho: distance from the object's centre to a robot's centre."""
        return self.object_radius + self.robot_radius


@struct.dataclass
class World:
    """One episode's static world: the arena box ``[0, width] x [0, height]``, cylinder
    slots (``cyl_on`` says which exist) and a gate ``x = gate_x`` with an opening
    ``(gate_lo, gate_hi)`` (an opening covering the arena's height means no gate)."""

    width: jnp.ndarray
    height: jnp.ndarray
    cyl_x: jnp.ndarray  # [K]
    cyl_y: jnp.ndarray  # [K]
    cyl_on: jnp.ndarray  # bool[K]
    cyl_r: jnp.ndarray
    gate_x: jnp.ndarray
    gate_lo: jnp.ndarray
    gate_hi: jnp.ndarray


def rigid_fit(ux, uy, ex, ey, w, body: Body):
    """Eq. (A4): the object's ``(Vx, Vy, Omega)`` from the robots' intended velocities
    ``(ux, uy)[n]``, their attachment directions ``(ex, ey)[n]`` and weights ``w[n]``."""
    rho = body.ring
    rpx, rpy = -rho * ey, rho * ex  # r_i^perp
    a = w.sum() + body.friction
    sx, sy = (w * rpx).sum(), (w * rpy).sum()
    big_ux, big_uy = (w * ux).sum(), (w * uy).sum()
    t = (w * (rpx * ux + rpy * uy)).sum()
    q = rho * rho * w.sum()
    schur = q + body.spin_friction - (sx * sx + sy * sy) / a
    omega = (t - (sx * big_ux + sy * big_uy) / a) / schur
    return (big_ux - omega * sx) / a, (big_uy - omega * sy) / a, omega


def _candidates(px, py, r, world: World):
    """Every contact candidate of discs ``(px, py, r)`` (any shape) with the world, as a
    list of ``(depth, nx, ny)``: overlap depth (``<= 0`` none) and unit push-out normal."""
    out = []
    for depth, nx, ny in ((r - px, 1.0, 0.0), (px + r - world.width, -1.0, 0.0),
                          (r - py, 0.0, 1.0), (py + r - world.height, 0.0, -1.0)):
        out.append((depth, nx, ny))

    def away(dx, dy, reach, exists):
        dist = jnp.sqrt(dx * dx + dy * dy)
        inv = 1.0 / jnp.where(dist > 0, dist, 1.0)
        return (jnp.where(exists, reach - dist, -jnp.inf), jnp.where(dist > 0, dx * inv, 1.0),
                dy * inv)

    for k in range(world.cyl_x.shape[0]):
        out.append(away(px - world.cyl_x[k], py - world.cyl_y[k], r + world.cyl_r,
                        world.cyl_on[k]))
    # the gate's two pieces (empty when the opening reaches the wall); vertical segments,
    # so the nearest point is (gate_x, clip(y, y0, y1))
    for y0, y1 in ((0.0, world.gate_lo), (world.gate_hi, world.height)):
        out.append(away(px - world.gate_x, py - jnp.clip(py, y0, y1), r, y1 > y0))
    return out


def _two_deepest(cands):
    """Elementwise over discs, the deepest and the second-deepest candidate: ``((d1, x1,
    y1), (d2, x2, y2))``, a tie to the earlier candidate. As two argmaxes over the stacked
    candidates: written as a chain of selects (the same values, bit for bit), XLA's CPU
    fusion recomputed the chain in many of its consumers at batches of 16-2048 episodes,
    and the env step cost up to 2.7x more (docs/benchmarks.md, 2026-12-24). The stack keeps
    the candidates' precision (float64 under ``jax_enable_x64``)."""
    shape = jnp.broadcast_shapes(*(jnp.shape(c[0]) for c in cands))
    dtype = jnp.result_type(float, *(v for c in cands for v in c))
    d, nx, ny = (jnp.stack([jnp.broadcast_to(jnp.asarray(c[k], dtype), shape)
                            for c in cands], -1) for k in range(3))
    first = jnp.argmax(d, -1)[..., None]
    rest = jnp.where(jnp.arange(len(cands)) == first, -jnp.inf, d)
    second = jnp.argmax(rest, -1)[..., None]
    pick = lambda a, i: jnp.take_along_axis(a, i, -1)[..., 0]  # noqa: E731
    return ((pick(d, first), pick(nx, first), pick(ny, first)),
            (pick(rest, second), pick(nx, second), pick(ny, second)))


def penetration(cx, cy, ex, ey, w, body: Body, world: World):
    """``(depth, nx, ny, tops)``: the deepest overlap of the aggregate at pose ``c`` (robot
    directions ``e``, weights ``w``) with the world and the unit normal pushing it out
    (``depth <= 0``: no overlap), and every disc's two deepest contacts (the object's and
    the robots') for :func:`resolve_contacts`."""
    rho = body.ring
    obj = _candidates(cx, cy, body.object_radius, world)
    rob = [(jnp.where(w > 0, d, -jnp.inf), nx, ny) for d, nx, ny in
           _candidates(cx + rho * ex, cy + rho * ey, body.robot_radius, world)]
    obj_top = _two_deepest(obj)
    rob_top = _two_deepest(rob)
    (od, ox, oy), (rd, rx, ry) = obj_top[0], rob_top[0]
    top = rd.max()
    pick = rd >= top
    count = jnp.maximum(pick.sum(), 1)
    rx, ry = jnp.where(pick, rx, 0.0).sum() / count, jnp.where(pick, ry, 0.0).sum() / count
    use_obj = od >= top
    return (jnp.maximum(od, top), jnp.where(use_obj, ox, rx), jnp.where(use_obj, oy, ry),
            (obj_top, rob_top))


def _after_push(tops, push, nx, ny):
    """The deepest overlap left after moving by ``push (nx, ny)``, linearised over every
    disc's two deepest contacts: each one's depth becomes ``d - push (n . n_c)``."""
    (o1, o2), (r1, r2) = tops

    def left(c):
        d, mx, my = c
        return d - push * (nx * mx + ny * my)

    return jnp.maximum(jnp.maximum(left(o1), left(o2)),
                       jnp.maximum(left(r1), left(r2)).max())


def attachments(theta, ax, ay):
    """World attachment directions ``e_i = R(theta) a_i`` (``theta`` within a few degrees of
    ``[-pi, pi]``)."""
    c, s = G.cos_sin(theta)
    return c * ax - s * ay, s * ax + c * ay


#: overlap (m) still accepted after the push-out: the second check is linearised, exact for
#: walls and first-order for curved contacts (error about shift^2 / (2 r), < 1e-4 m here)
CONTACT_TOL = 1e-3


def resolve_contacts(cx, cy, theta, nx_, ny_, nth, ax, ay, w, body: Body, world: World):
    """The pose after a proposed move ``(cx, cy, theta) -> (nx_, ny_, nth)``: the proposed
    pose if it does not penetrate the world; else pushed out along the deepest contact's
    normal by its depth; the old pose if that still penetrates something (the depth after
    the push, ``d - depth (n . n_c)``, of each disc's two deepest contacts, over
    ``CONTACT_TOL``). Returns ``(cx, cy,
    theta, ex, ey, blocked)``: the pose, its attachment directions, and whether the move was
    changed."""
    ex, ey = attachments(nth, ax, ay)
    depth, nx, ny, tops = penetration(nx_, ny_, ex, ey, w, body, world)
    hit = depth > 0
    push = jnp.where(hit, depth, 0.0)
    after = _after_push(tops, push, nx, ny)
    stuck = hit & (after > CONTACT_TOL)
    ox, oy = attachments(theta, ax, ay)
    return (jnp.where(stuck, cx, nx_ + push * nx), jnp.where(stuck, cy, ny_ + push * ny),
            jnp.where(stuck, theta, nth), jnp.where(stuck, ox, ex), jnp.where(stuck, oy, ey),
            hit)


def ray_directions(hx, hy, num_rays: int):
    """``(dx, dy)[n, K]``: the world directions of each robot's ``num_rays`` sensors, sensor
    ``k`` at ``2 pi k / K`` from the heading ``(hx, hy)[n]`` (no trigonometry per step)."""
    ang = 2 * np.pi * np.arange(num_rays) / num_rays
    bx, by = jnp.asarray(np.cos(ang), jnp.float32), jnp.asarray(np.sin(ang), jnp.float32)
    hx, hy = hx[:, None], hy[:, None]
    return hx * bx - hy * by, hx * by + hy * bx


def neighbour_offsets(max_robots: int) -> tuple[int, ...]:
    """Ring offsets whose robots can be seen past the object: +-1, and +-2 when more than
    four robots may be in use (checked against all pairs in the tests)."""
    return (1, -1) if max_robots <= 4 else (1, -1, 2, -2)


def proximity_readings(cx, cy, ex, ey, hx, hy, w, n_use, body: Body, world: World,
                       num_rays: int, sensor_range):
    """``p[n, K]``: every robot's proximity readings (zero for robots with ``w == 0``).

    ``(ex, ey)`` are the robots' attachment directions, ``(hx, hy)`` their base headings,
    ``n_use`` the number of robots on the ring (traced), ``w`` which of them are attached.
    """
    rho = body.ring
    ox, oy = (cx + rho * ex)[:, None], (cy + rho * ey)[:, None]
    dx, dy = ray_directions(hx, hy, num_rays)
    near = G.ray_box_inside(ox, oy, dx, dy, 0.0, 0.0, world.width, world.height)
    near = jnp.minimum(near, G.ray_wall_with_gap(ox, oy, dx, dy, world.gate_x, 0.0,
                                                 world.height, world.gate_lo, world.gate_hi))
    for k in range(world.cyl_x.shape[0]):
        t = G.ray_circle(ox, oy, dx, dy, world.cyl_x[k], world.cyl_y[k], world.cyl_r)
        near = jnp.minimum(near, jnp.where(world.cyl_on[k], t, jnp.inf))
    n = ex.shape[0]
    idx = jnp.arange(n)
    for m in neighbour_offsets(n):
        # robot i's ring neighbour j = (i + m) mod n_use sits at e_i rotated by 2 pi m / n_use
        ang = 2 * jnp.pi * m / n_use
        c, s = G.cos_sin(jnp.where(ang > jnp.pi, ang - 2 * jnp.pi,
                                   jnp.where(ang < -jnp.pi, ang + 2 * jnp.pi, ang)))
        jx, jy = cx + rho * (c * ex - s * ey), cy + rho * (s * ex + c * ey)
        j = jnp.mod(idx + m, n_use)
        there = (w[j] > 0) & (j != idx)
        t = G.ray_circle(ox, oy, dx, dy, jx[:, None], jy[:, None], body.robot_radius)
        near = jnp.minimum(near, jnp.where(there[:, None], t, jnp.inf))
    behind = G.ray_circle(ox, oy, dx, dy, cx, cy, body.object_radius)
    p = jnp.where(near < behind, G.proximity(near, body.robot_radius, sensor_range), 0.0)
    return jnp.where((w > 0)[:, None], p, 0.0)
