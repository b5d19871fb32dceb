"""Olfati-Saber flocking (IEEE TAC 2006, Algorithm 3) with La, Lim and Sheng's navigation
term (paper 000, eq. 1-5), as pure functions over structure-of-arrays.

Layout: every per-robot quantity is one array per coordinate, ``[n, *batch]`` (agents
first, any number of trailing batch axes), so the pairwise terms are ``[n, n, *batch]``
with the batch innermost. Measured on the project's 2-core CPU, that layout is about 4x
faster than vmapping ``(n, 2)`` arrays; the same functions run unbatched (``batch = ()``)
inside a vmapped env step.

The control law (paper eq. 4) is ``u_i = f^f_i + f^o_i + f^n_i`` with

* ``f^f`` (alpha-agents, Olfati-Saber eq. 23 / Algorithm 3's first two terms)::

      c1a sum_j phi_a(||p_j - p_i||_s) n_ij + c2a sum_j a_ij (v_j - v_i)

  where ``||z||_s = (sqrt(1 + eps ||z||^2) - 1) / eps`` (sigma-norm), ``n_ij = (p_j - p_i) /
  sqrt(1 + eps ||p_j - p_i||^2)`` (its gradient), ``phi_a(z) = rho_h(z / r_s) phi(z - d_s)``,
  ``phi(z) = ((a + b) sigma_1(z + c) + (a - b)) / 2``, ``sigma_1(z) = z / sqrt(1 + z^2)``,
  ``c = |a - b| / sqrt(4 a b)``, ``a_ij = rho_h(||p_j - p_i||_s / r_s)`` and ``r_s, d_s`` the
  sigma-norms of the active range ``r_a = k_c d`` and the lattice distance ``d``;
* ``f^o`` (beta-agents): for a circular obstacle of centre ``y_k`` and radius ``R_k`` the
  closest point ``q_ik = mu p_i + (1 - mu) y_k``, ``mu = R_k / ||p_i - y_k||``, moving with
  ``v_ik = mu P v_i``, ``P = I - a a^T``, ``a = (p_i - y_k) / ||p_i - y_k||`` (Olfati-Saber
  Lemma 4); the term is ``c1b sum_k phi_b(||q_ik - p_i||_s) n_ik + c2b sum_k b_ik (v_ik -
  v_i)`` with ``phi_b(z) = rho_h(z / d_b)(sigma_1(z - d_b) - 1)`` (repulsive only) and
  ``b_ik = rho_h(||q_ik - p_i||_s / d_b)``. A moving obstacle (a predator) adds its own
  velocity to ``v_ik``: ``v_ik = mu P (v_i - w_k) + w_k``;
* ``f^n`` (gamma navigation with the local-centroid terms of paper 000, Sec. II)::

      -c1t (p_i - p_t) - c2t (v_i - v_t) - c1l (pbar_i - p_t) - c2l (vbar_i - v_t)

  with ``pbar_i, vbar_i`` the means over ``N_i^a`` and ``i`` itself.

Motion is the double integrator of eq. 1, stepped semi-implicitly (``v += u dt`` then
``p += v dt``), which stays stable at larger ``dt`` than explicit Euler.

The bump function ``rho_h`` is ``1`` below ``h``, ``(1 + cos(pi (z - h) / (1 - h))) / 2`` on
``[h, 1]`` and ``0`` above. ``bump="poly"`` (default) evaluates the same curve as
``(1 - sin(pi y)) / 2``, ``y = x - 1/2``, with an odd degree-11 Taylor polynomial for the sine
(error below 6e-8 on the whole interval): ``cos`` runs at a tenth of ``sqrt``'s rate on this
CPU. ``bump="cos"`` is the exact form, kept for the fidelity tests.

Constants not given by paper 000 are Olfati-Saber 2006's (``a = b = 5``, ``h_a = 0.2``,
``h_b = 0.9``, ``d' = 0.6 d``, ``r' = 1.2 d'``) and La and Sheng's gains (``c1a = 30``,
``c1b = 1500``, ``c1t = c1l = 1.1``, every ``c2 = 2 sqrt(c1)``); all are fields of
:class:`FlockingParams`, so they can be traced and swept.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
from flax import struct

#: Taylor coefficients of sin(pi y) in odd powers of y, y in [-1/2, 1/2]
_SIN_PI = tuple((-1) ** k * math.pi ** (2 * k + 1) / math.factorial(2 * k + 1)
                for k in range(6))


@struct.dataclass
class FlockingParams:
    """Gains and ranges of the control law (traced leaves, swept like any param)."""

    d: float = 16.0  # lattice (desired inter-robot) distance, paper 000 Sec. VI-A
    kc: float = 1.2  # active range r_a = kc d = 19.2
    eps: float = 0.1  # sigma-norm
    a: float = 5.0
    b: float = 5.0
    h_alpha: float = 0.2
    h_beta: float = 0.9
    d_obstacle: float = 9.6  # d' = 0.6 d: how close a robot lets an obstacle come
    c1_alpha: float = 30.0
    c2_alpha: float = 2.0 * math.sqrt(30.0)
    c1_beta: float = 1500.0
    c2_beta: float = 2.0 * math.sqrt(1500.0)
    c1_target: float = 1.1
    c2_target: float = 2.0 * math.sqrt(1.1)
    c1_local: float = 1.1
    c2_local: float = 2.0 * math.sqrt(1.1)

    @property
    def r_a(self):
        return self.kc * self.d


def sigma_norm(z2, eps):
    """``||z||_s`` from the squared Euclidean norm ``z2``."""
    return (jnp.sqrt(1.0 + eps * z2) - 1.0) / eps


def sigma_1(z):
    return z / jnp.sqrt(1.0 + z * z)


def bump(z, h, form: str = "poly"):
    """``rho_h(z)``: 1 on [0, h), a smooth fall to 0 on [h, 1], 0 beyond."""
    x = jnp.clip((z - h) / (1.0 - h), 0.0, 1.0)
    if form == "cos":
        return 0.5 * (1.0 + jnp.cos(jnp.pi * x))
    if form != "poly":
        raise ValueError(f"bump form must be 'poly' or 'cos', not {form!r}")
    y = x - 0.5
    y2 = y * y
    s = _SIN_PI[-1]
    for c in _SIN_PI[-2::-1]:
        s = s * y2 + c
    return 0.5 - 0.5 * s * y


def phi(z, a, b):
    c = jnp.abs(a - b) / jnp.sqrt(4.0 * a * b)
    return 0.5 * ((a + b) * sigma_1(z + c) + (a - b))


def phi_alpha(z, params: FlockingParams, form: str = "poly"):
    """Pairwise action function: repulsive below ``d``, attractive to ``r_a``, 0 beyond."""
    r_s = sigma_norm(params.r_a ** 2, params.eps)
    d_s = sigma_norm(params.d ** 2, params.eps)
    return bump(z / r_s, params.h_alpha, form) * phi(z - d_s, params.a, params.b)


def phi_beta(z, d_beta, h_beta, form: str = "poly"):
    """Obstacle action function: repulsive only, 0 beyond ``d_beta`` (sigma-norm units)."""
    return bump(z / d_beta, h_beta, form) * (sigma_1(z - d_beta) - 1.0)


def alpha_pairs(dx, dy, dvx, dvy, params: FlockingParams, form: str = "poly", weight=None):
    """Each pair's share of ``f^f``, ``(x, y)``: the gradient term along ``p_j - p_i =
    (dx, dy)`` and the velocity consensus on ``v_j - v_i = (dvx, dvy)``, scaled by
    ``weight`` (an in-use mask) where given. Over all pairs (:func:`alpha_term`) or a
    gathered few (the neighbour-limited bench kernel), so the law is written once."""
    root = jnp.sqrt(1.0 + params.eps * (dx * dx + dy * dy))
    z = (root - 1.0) / params.eps
    r_s = sigma_norm(params.r_a ** 2, params.eps)
    d_s = sigma_norm(params.d ** 2, params.eps)
    w = bump(z / r_s, params.h_alpha, form)
    if weight is not None:
        w = w * weight
    grad = params.c1_alpha * w * phi(z - d_s, params.a, params.b) / root
    cons = params.c2_alpha * w
    return grad * dx + cons * dvx, grad * dy + cons * dvy


def alpha_term(px, py, vx, vy, active, params: FlockingParams, form: str = "poly"):
    """``f^f``: gradient and velocity-consensus terms over the active neighbours.

    The diagonal needs no mask: ``n_ii = 0`` and ``v_i - v_i = 0``."""
    fx, fy = alpha_pairs(px[None] - px[:, None], py[None] - py[:, None],  # [i, j]: p_j - p_i
                         vx[None] - vx[:, None], vy[None] - vy[:, None], params, form,
                         active[None].astype(px.dtype))
    return jnp.sum(fx, axis=1), jnp.sum(fy, axis=1)


def beta_term(px, py, vx, vy, ox, oy, radius, wx, wy, present, d_obstacle, c1, c2,
              params: FlockingParams, form: str = "poly"):
    """``f^o`` against circles ``[K, *batch]`` (centre, radius, velocity ``w``, in-use mask).

    A radius of 0 is a point obstacle (a predator): its beta-agent is the point itself."""
    rx = px[:, None] - ox[None]  # [i, k]: p_i - y_k
    ry = py[:, None] - oy[None]
    dist = jnp.sqrt(rx * rx + ry * ry)
    safe = jnp.maximum(dist, 1e-6)
    mu = jnp.minimum(radius[None] / safe, 1.0)
    ax, ay = rx / safe, ry / safe
    # q_ik - p_i = -(1 - mu)(p_i - y_k)
    qx, qy = -(1.0 - mu) * rx, -(1.0 - mu) * ry
    rvx, rvy = vx[:, None] - wx[None], vy[:, None] - wy[None]
    along = ax * rvx + ay * rvy
    bvx = mu * (rvx - along * ax) + wx[None]
    bvy = mu * (rvy - along * ay) + wy[None]
    root = jnp.sqrt(1.0 + params.eps * (qx * qx + qy * qy))
    z = (root - 1.0) / params.eps
    d_b = sigma_norm(d_obstacle ** 2, params.eps)
    w = bump(z / d_b, params.h_beta, form) * present[None].astype(px.dtype)
    grad = c1 * w * (sigma_1(z - d_b) - 1.0) / root
    ux = jnp.sum(grad * qx + c2 * w * (bvx - vx[:, None]), axis=1)
    uy = jnp.sum(grad * qy + c2 * w * (bvy - vy[:, None]), axis=1)
    return ux, uy


def neighbours(px, py, active, r_a):
    """``bool[n, n, *batch]``: ``j in N_i^a`` (eq. 2 and 10): ``0 < ||p_j - p_i|| <= r_a``,
    both active (so ``j != i``, and coincident robots are not neighbours)."""
    dx = px[None] - px[:, None]
    dy = py[None] - py[:, None]
    d2 = dx * dx + dy * dy
    return (d2 > 0) & (d2 <= r_a * r_a) & active[None] & active[:, None]


def navigation_term(px, py, vx, vy, tx, ty, tvx, tvy, adjacency, params: FlockingParams):
    """``f^n``: track the target ``(p_t, v_t)`` (per robot, ``[n, *batch]``) and pull the
    local centroid of ``N_i^a`` and ``i`` onto it."""
    w = adjacency.astype(px.dtype)
    count = 1.0 + jnp.sum(w, axis=1)
    centroid = tuple((a + jnp.sum(w * a[None], axis=1)) / count for a in (px, py, vx, vy))
    return navigation_pull(px, py, vx, vy, tx, ty, tvx, tvy, centroid, params)


def navigation_pull(px, py, vx, vy, tx, ty, tvx, tvy, centroid, params: FlockingParams):
    """``f^n`` from the local centroid ``(p_b, v_b)`` (x, y, vx, vy) of each robot's
    neighbourhood and itself, however that neighbourhood was found."""
    pbx, pby, vbx, vby = centroid
    ux = (-params.c1_target * (px - tx) - params.c2_target * (vx - tvx)
          - params.c1_local * (pbx - tx) - params.c2_local * (vbx - tvx))
    uy = (-params.c1_target * (py - ty) - params.c2_target * (vy - tvy)
          - params.c1_local * (pby - ty) - params.c2_local * (vby - tvy))
    return ux, uy


def integrate(px, py, vx, vy, ux, uy, dt):
    """Eq. 1, semi-implicit Euler."""
    vx = vx + dt * ux
    vy = vy + dt * uy
    return px + dt * vx, py + dt * vy, vx, vy
