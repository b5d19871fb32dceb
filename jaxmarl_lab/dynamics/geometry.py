"""Planar geometry: analytic ray casts and closest points, elementwise over broadcast arrays.

Every function takes coordinates as separate arrays (structure of arrays: ``ox, oy`` rather
than an ``[..., 2]`` axis) and broadcasts them, so a caller can lay out robots, rays and
targets on whatever axes it likes and XLA fuses the arithmetic into one loop. Ray
directions ``(dx, dy)`` are unit vectors. A ray cast returns the distance ``t >= 0`` along
the ray to the first hit, ``inf`` when there is none, and ``0`` when the origin is already
inside (or on) a solid target. No trigonometry and no linear solves: a ray against a circle
is one quadratic (one ``sqrt``), a ray against a segment is two 2-D cross products.

:func:`proximity` turns a hit distance into the thesis's sensor reading (Sec. 3.1.2):
``1`` at contact with the sensing body's rim, falling linearly to ``0`` at ``range`` beyond
the rim, ``0`` for nothing in range.
"""

from __future__ import annotations

import jax.numpy as jnp

INF = jnp.inf


def ray_circle(ox, oy, dx, dy, cx, cy, r):
    """Distance from ``(ox, oy)`` along ``(dx, dy)`` to the disc of radius ``r`` at ``(cx,
    cy)``: the smaller root of ``|o + t d - c|^2 = r^2``; ``0`` from inside, ``inf`` on a
    miss (the line misses the circle or the circle lies behind the origin)."""
    px, py = cx - ox, cy - oy
    b = px * dx + py * dy  # projection of the centre on the ray
    c = px * px + py * py - r * r  # > 0 outside the disc
    disc = b * b - c
    hit = (disc >= 0) & (b >= 0)
    t = b - jnp.sqrt(jnp.maximum(disc, 0.0))
    return jnp.where(c <= 0, 0.0, jnp.where(hit, t, INF))


def cross(ax, ay, bx, by):
    return ax * by - ay * bx


def ray_segment(ox, oy, dx, dy, ax, ay, bx, by):
    """Distance along the ray to the segment ``a-b`` (``inf`` on a miss, for a ray parallel
    to the segment and for a degenerate segment ``a == b``). Solves ``o + t d = a + s (b -
    a)`` with ``t >= 0``, ``0 <= s <= 1`` by Cramer's rule."""
    ex, ey = bx - ax, by - ay
    wx, wy = ax - ox, ay - oy
    den = cross(dx, dy, ex, ey)
    ok = den != 0
    safe = jnp.where(ok, den, 1.0)
    t = cross(wx, wy, ex, ey) / safe
    s = cross(wx, wy, dx, dy) / safe
    hit = ok & (t >= 0) & (s >= 0) & (s <= 1)
    return jnp.where(hit, t, INF)


def ray_box_inside(ox, oy, dx, dy, x0, y0, x1, y1):
    """Distance along the ray to the boundary of the box ``[x0, x1] x [y0, y1]`` from an
    origin inside it (the arena's walls): the nearer of the exits through the vertical and
    the horizontal sides."""
    tx = jnp.where(dx > 0, (x1 - ox) / jnp.where(dx > 0, dx, 1.0),
                   jnp.where(dx < 0, (x0 - ox) / jnp.where(dx < 0, dx, -1.0), INF))
    ty = jnp.where(dy > 0, (y1 - oy) / jnp.where(dy > 0, dy, 1.0),
                   jnp.where(dy < 0, (y0 - oy) / jnp.where(dy < 0, dy, -1.0), INF))
    return jnp.maximum(jnp.minimum(tx, ty), 0.0)


def ray_wall_with_gap(ox, oy, dx, dy, xw, y0, y1, gap_lo, gap_hi):
    """Distance along the ray to a vertical wall ``x = xw`` from ``y0`` to ``y1`` with an
    opening ``(gap_lo, gap_hi)`` (the gate): the same as :func:`ray_segment` against its two
    pieces ``[y0, gap_lo]`` and ``[gap_hi, y1]``, in one division. A gap covering the whole
    wall gives no hit."""
    ok = dx != 0
    t = (xw - ox) / jnp.where(ok, dx, 1.0)
    y = oy + t * dy
    on_wall = ((y >= y0) & (y <= gap_lo)) | ((y >= gap_hi) & (y <= y1))
    return jnp.where(ok & (t >= 0) & on_wall, t, INF)


def closest_on_segment(px, py, ax, ay, bx, by):
    """The point of segment ``a-b`` nearest to ``(px, py)`` (``a`` for a degenerate one)."""
    ex, ey = bx - ax, by - ay
    ee = ex * ex + ey * ey
    s = jnp.clip(((px - ax) * ex + (py - ay) * ey) / jnp.where(ee > 0, ee, 1.0), 0.0, 1.0)
    return ax + s * ex, ay + s * ey


def proximity(t, body_radius, sensor_range):
    """Sensor reading of a hit at distance ``t`` from the sensing body's centre: ``1`` at
    contact (``t <= body_radius``), linear down to ``0`` at ``sensor_range`` beyond the rim,
    ``0`` for no hit (``t = inf``)."""
    return jnp.clip(1.0 - (t - body_radius) / sensor_range, 0.0, 1.0)


# -- trigonometry without libm calls (cos runs at a tenth of sqrt's rate on these CPUs) ----

_ATAN = (0.99997726, -0.33262347, 0.19354346, -0.11643287, 0.05265332, -0.01172120)


def atan2(y, x):
    """``arctan2(y, x)`` by an odd degree-11 minimax polynomial on ``[0, 1]`` and octant
    folding: absolute error below 1e-5 rad (tested), in ``[-pi, pi]``; ``atan2(0, 0) = 0``."""
    ax, ay = jnp.abs(x), jnp.abs(y)
    big, small = jnp.maximum(ax, ay), jnp.minimum(ax, ay)
    t = small / jnp.where(big > 0, big, 1.0)
    t2 = t * t
    poly = _ATAN[-1]
    for c in _ATAN[-2::-1]:
        poly = poly * t2 + c
    r = t * poly
    r = jnp.where(ay > ax, 0.5 * jnp.pi - r, r)
    r = jnp.where(x < 0, jnp.pi - r, r)
    return jnp.where(y < 0, -r, r)


def cos_sin(x):
    """``(cos x, sin x)`` for ``x`` in ``[-pi, pi]`` (wrap first): Taylor series of degree
    10 and 11 at ``x / 2`` and the double-angle formulas; absolute error below 2e-6 in float32
    (1.1e-6 measured)."""
    h = 0.5 * x
    h2 = h * h
    c = 1.0 + h2 * (-1 / 2 + h2 * (1 / 24 + h2 * (-1 / 720 + h2 * (1 / 40320 + h2 * (
        -1 / 3628800)))))
    s = h * (1.0 + h2 * (-1 / 6 + h2 * (1 / 120 + h2 * (-1 / 5040 + h2 * (1 / 362880 + h2 * (
        -1 / 39916800))))))
    return c * c - s * s, 2.0 * c * s
